"""A YAML loader for untrusted scenario text: safe, strict, and bounded.

On top of PyYAML's ``SafeLoader`` (no tags that build Python objects):

* a duplicate key is an error naming the key and both lines (PyYAML keeps the last);
* a key must be a string (``1: 2``, ``on: …`` and ``null: …`` are refused with the line:
  YAML 1.1 reads ``on``/``off``/``yes``/``no`` as booleans);
* nesting deeper than :data:`MAX_DEPTH` is refused before Python's recursion limit is
  reached in PyYAML's recursive composer;
* a document whose aliases expand to more than :data:`MAX_NODES` nodes (an "alias
  bomb": a few lines that stand for billions of nodes) is refused before anything walks
  it; the structure returned is a plain tree (no shared sub-structures), so a later
  change of one key cannot change another and no later walk meets the expansion;
* a document of more than :data:`MAX_NODES` written nodes (a flat list of millions of
  items) is refused while it is composed, after a bounded amount of work;
* YAML 1.2 numbers (the core schema), not PyYAML's YAML 1.1: ``1e3`` and ``2.5e-4``
  are floats (PyYAML reads them as strings unless they have a dot and a signed
  exponent); ``1:30`` is a string (1.1: the sexagesimal 90), ``010`` is ten (1.1:
  octal 8), ``0o10`` octal and ``0x10`` hexadecimal, ``1_000`` a string; an integer of
  more than :data:`MAX_DIGITS` digits is refused with the line.

Every refusal is a :class:`yaml.YAMLError`, which callers already turn into their own
input error.
"""

from __future__ import annotations

import re
from typing import Any

import yaml
from yaml.composer import ComposerError
from yaml.constructor import ConstructorError
from yaml.nodes import MappingNode, Node, SequenceNode

from pvfc.safeio.render import quote

#: deepest nesting of mappings and lists accepted (a scenario nests about 4 levels)
MAX_DEPTH = 50
#: most nodes a document may stand for once its aliases are expanded
MAX_NODES = 100_000
#: longest integer literal (digits): far beyond 64 bits, short of Python's 4300
MAX_DIGITS = 1000

_MERGE = "tag:yaml.org,2002:merge"
_FLOAT_12 = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+
        |[-+]?\.[0-9][0-9_]*(?:[eE][-+]?[0-9]+)?)$""",
    re.X,
)
_INT = "tag:yaml.org,2002:int"
_FLOAT = "tag:yaml.org,2002:float"
# the YAML 1.2 core schema's numbers (https://yaml.org/spec/1.2.2/#1032-tag-resolution)
_INT_CORE = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT_CORE = re.compile(
    r"""^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?
        |[-+]?[0-9]+[eE][-+]?[0-9]+
        |[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$""",
    re.X,
)


class AliasBombError(ComposerError):
    """The document's aliases expand to more than :data:`MAX_NODES` nodes."""


class StrictLoader(yaml.SafeLoader):
    """``SafeLoader`` with the checks of this module (see the module docstring).

    Parameters
    ----------
    stream : str, bytes or file
        The YAML text, as for :class:`yaml.SafeLoader`.
    """

    def __init__(self, stream: Any) -> None:
        super().__init__(stream)
        self._depth = 0
        self._nodes = 0

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        """Compose one node, refusing nesting deeper than :data:`MAX_DEPTH` levels.

        Parameters
        ----------
        parent : Node or None
            The enclosing node (``None`` at the document's root).
        index : Any
            The node's key or index within ``parent``.

        Returns
        -------
        Node
        """
        self._depth += 1
        self._nodes += 1
        try:
            if self._nodes > MAX_NODES:
                raise ComposerError(
                    None,
                    None,
                    f"the document has more than {MAX_NODES} values",
                    self.peek_event().start_mark,
                )
            if self._depth > MAX_DEPTH:
                raise ComposerError(
                    None,
                    None,
                    f"nested deeper than {MAX_DEPTH} levels",
                    self.peek_event().start_mark,
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_document(self, node: Node) -> Any:
        """Construct the document once its aliases are checked (:data:`MAX_NODES`, :data:`MAX_DEPTH`).

        Shared (aliased) objects are copied, so that changing one place of the result never
        changes another.

        Parameters
        ----------
        node : Node
            The document's root node.

        Returns
        -------
        Any
            The Python data.
        """
        _expanded_size(node, {})
        return _unshare(super().construct_document(node))

    def construct_mapping(self, node: Node, deep: bool = False) -> dict:
        """Construct a mapping whose keys are strings, each given once.

        Parameters
        ----------
        node : MappingNode
            The mapping's node.
        deep : bool
            Construct the values in full at once (as :class:`yaml.SafeLoader`).

        Returns
        -------
        dict

        Raises
        ------
        yaml.constructor.ConstructorError
            A key that is not a string, or a duplicate key (both lines are named).
        """
        if isinstance(node, MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == _MERGE:
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                if not isinstance(key, str):
                    raise ConstructorError(
                        "while constructing a mapping",
                        node.start_mark,
                        f"key {quote(key)} (line {line}) is not a string; "
                        "quote it if it is meant as a name",
                        key_node.start_mark,
                    )
                if key in seen:
                    raise ConstructorError(
                        "while constructing a mapping",
                        node.start_mark,
                        f"duplicate key {quote(key)} (lines {seen[key]} and {line})",
                        key_node.start_mark,
                    )
                seen[key] = line
        return super().construct_mapping(node, deep=deep)


def _construct_int(loader: StrictLoader, node: Node) -> int:
    """A YAML 1.2 integer: decimal (``010`` is ten), ``0o`` octal, ``0x`` hexadecimal."""
    text = loader.construct_scalar(node)
    if len(text) > MAX_DIGITS:
        raise ConstructorError(
            None, None, f"an integer of {len(text)} digits (at most {MAX_DIGITS})",
            node.start_mark,
        )  # fmt: skip
    if text.startswith(("0o", "0x")):
        return int(text[2:], 8 if text[1] == "o" else 16)
    return int(text, 10)


# numbers by the YAML 1.2 core schema: PyYAML's 1.1 int and float resolvers replaced
StrictLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (_INT, _FLOAT)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
StrictLoader.add_implicit_resolver(_INT, _INT_CORE, list("-+0123456789"))
StrictLoader.add_implicit_resolver(_FLOAT, _FLOAT_CORE, list("-+0123456789."))
StrictLoader.add_constructor(_INT, _construct_int)


class StrictDumper(yaml.SafeDumper):
    """``SafeDumper`` that quotes the strings :class:`StrictLoader` would read as numbers
    (``"1e3"``), so that what it writes reads back the same."""


StrictDumper.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_12, list("-+0123456789."))
# and those of the YAML 1.2 core schema (a name "0o10" is written quoted)
StrictDumper.add_implicit_resolver(_INT, _INT_CORE, list("-+0123456789"))
StrictDumper.add_implicit_resolver(_FLOAT, _FLOAT_CORE, list("-+0123456789."))


def dump(data: Any) -> str:
    """``data`` as YAML text that :func:`load` reads back unchanged (keys in order).

    Parameters
    ----------
    data : Any
        Plain data: dicts, lists, strings, numbers, booleans, ``None``.

    Returns
    -------
    str
        The YAML text.
    """
    return yaml.dump(data, Dumper=StrictDumper, sort_keys=False, allow_unicode=False)


def _expanded_size(node: Node, memo: dict[int, tuple[int, int]], depth: int = 1) -> tuple[int, int]:
    """``(nodes, height)`` that ``node`` stands for with every alias expanded.

    Each distinct node is visited once and its result remembered, so an alias bomb
    costs its written size, not its expanded size. Raises :class:`AliasBombError`
    past :data:`MAX_NODES` nodes or :data:`MAX_DEPTH` levels (aliases of aliases nest
    deeper than the text shows).
    """
    got = memo.get(id(node))
    if got is None:
        if depth > MAX_DEPTH:
            raise AliasBombError(
                None, None, f"aliases nest deeper than {MAX_DEPTH} levels", node.start_mark
            )
        memo[id(node)] = (MAX_NODES + 1, MAX_DEPTH + 1)  # a recursive alias: unbounded
        if isinstance(node, SequenceNode):
            children = node.value
        elif isinstance(node, MappingNode):
            children = [n for pair in node.value for n in pair]
        else:
            children = []
        size, height = 1, 1
        for child in children:
            n, h = _expanded_size(child, memo, depth + 1)
            size += n
            height = max(height, h + 1)
            if size > MAX_NODES:
                break
        got = memo[id(node)] = (size, height)
    if got[0] > MAX_NODES:
        raise AliasBombError(
            None,
            None,
            f"the document's aliases expand to more than {MAX_NODES} nodes",
            node.start_mark,
        )
    if depth - 1 + got[1] > MAX_DEPTH:
        raise AliasBombError(
            None, None, f"aliases nest deeper than {MAX_DEPTH} levels", node.start_mark
        )
    return got


def _unshare(value: Any) -> Any:
    """A copy of ``value`` in which no list or mapping occurs twice (bounded: the size
    was checked before), every string checked to be valid Unicode."""
    if isinstance(value, dict):
        return {_text(k): _unshare(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_unshare(v) for v in value]
    if isinstance(value, str):
        return _text(value)
    return value


def _text(s: Any) -> Any:
    # "\ud800" escapes make lone surrogates, which no file, terminal or JSON can hold
    if isinstance(s, str):
        try:
            s.encode("utf-8")
        except UnicodeEncodeError:
            raise ConstructorError(
                None, None, f"invalid Unicode in the string {quote(s)} (a lone surrogate)"
            ) from None
    return s


def load(text: str) -> Any:
    """Parse one YAML document with :class:`StrictLoader`.

    Parameters
    ----------
    text
        The document.

    Returns
    -------
    Any
        Plain Python data (dicts, lists, strings, numbers, …) forming a tree.

    Raises
    ------
    yaml.YAMLError
        Invalid YAML, or one of the refusals of this module.
    ValueError
        An integer too long for Python to convert (more than 4300 digits).
    """
    loader = StrictLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()
