"""Quoting user values in messages, with a bound on the text and on the work.

Every message that shows a value the user gave (a scenario's key, a ``--set`` value,
an attribute of a result file) goes through :func:`quote`. A YAML document can make a
small file into a structure of billions of nodes by aliases (``&a [*b, *b, …]``), and
an integer of a million digits is a few hundred kilobytes of text; ``repr`` of either
would hang the program or flood the terminal. :func:`quote` looks at a bounded number
of items at a bounded depth and cuts its text at ``limit`` characters.
"""

from __future__ import annotations

import reprlib

#: longest quoted value in a message (characters)
LIMIT = 200


class _Bounded(reprlib.Repr):
    def __init__(self) -> None:
        super().__init__()
        # at most 6 items at each of 4 levels: a few thousand items visited, whatever
        # the structure behind them
        self.maxlevel = 4
        self.maxtuple = self.maxlist = self.maxarray = self.maxset = 6
        self.maxfrozenset = self.maxdeque = self.maxdict = 6
        self.maxstring = LIMIT
        self.maxlong = 60
        self.maxother = LIMIT

    def repr_int(self, x: int, level: int) -> str:
        # repr() of a huge int is quadratic and, past 4300 digits, an error (Python 3.11)
        if x.bit_length() > 190:
            return f"<integer of about {int(x.bit_length() * 0.30103) + 1} digits>"
        return super().repr_int(x, level)

    def repr_dict(self, x: dict, level: int) -> str:
        # reprlib sorts all the keys first; keep the given order and stop early
        n = len(x)
        if n == 0:
            return "{}"
        if level <= 0:
            return "{...}"
        parts = []
        for i, (k, v) in enumerate(x.items()):
            if i >= self.maxdict:
                parts.append("...")
                break
            parts.append(f"{self.repr1(k, level - 1)}: {self.repr1(v, level - 1)}")
        return "{" + ", ".join(parts) + "}"

    def repr_instance(self, x: object, level: int) -> str:
        if isinstance(x, bytes | bytearray):
            head = bytes(x[: self.maxstring])
            return repr(head) + ("..." if len(x) > self.maxstring else "")
        try:
            s = repr(x)
        except Exception:  # a foreign object whose __repr__ fails must not hide the message
            return f"<{type(x).__name__}>"
        return s if len(s) <= self.maxother else s[: self.maxother - 3] + "..."


_REPR = _Bounded()


def quote(value: object, limit: int = LIMIT) -> str:
    """``repr(value)`` for a message: at most ``limit`` characters, bounded work.

    Parameters
    ----------
    value
        Any value, e.g. a parsed YAML structure (shared sub-structures are visited as
        often as they occur, but only a bounded number of items is visited at all).
    limit
        Longest result; longer text is cut and ends in ``…``.

    Returns
    -------
    str
        The quoted value.
    """
    try:
        s = _REPR.repr(value)
    except RecursionError:
        s = f"<{type(value).__name__} nested too deeply>"
    if len(s) > limit:
        s = s[: limit - 1] + "…"
    return s


def clip(text: str, limit: int = 4 * LIMIT) -> str:
    """``text`` cut to ``limit`` characters (a message built from user data).

    Parameters
    ----------
    text : str
        The message.
    limit : int
        Largest length in characters (the last one becomes ``…`` when cut).

    Returns
    -------
    str
    """
    return text if len(text) <= limit else text[: limit - 1] + "…"


#: characters a terminal acts on (C0 but tab, DEL, C1; the line and paragraph
#: separators; bidirectional overrides and isolates that reorder what is shown),
#: printed as escapes in every user string
_CONTROL = {c: f"\\x{c:02x}" for c in (*range(0x20), 0x7F, *range(0x80, 0xA0)) if c != 0x09}
_CONTROL.update({c: f"\\u{c:04x}"
                 for c in (0x2028, 0x2029, *range(0x202A, 0x202F), *range(0x2066, 0x206A))})
_CONTROL[0x0A] = "\\n"


def plain(value, newlines: bool = False) -> str:
    """``str(value)`` with the characters a terminal would act on written as escapes
    (``ESC`` as ``\\x1b``: no clear screen, no window title, no colour).

    Parameters
    ----------
    value
        Anything; its ``str``.
    newlines : bool
        Keep line breaks (a report of several lines); else ``\\n`` too is escaped, so
        that a name cannot start a line of its own (a forged ``error:`` line).

    Returns
    -------
    str
    """
    s = str(value)
    if newlines:
        return "\n".join(line.translate(_CONTROL) for line in s.split("\n"))
    return s.translate(_CONTROL)
