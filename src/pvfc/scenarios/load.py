"""Loading scenarios: packaged presets, YAML and TOML files, dotted overrides."""

from __future__ import annotations

import copy
import itertools
import os
import re
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from pvfc.registry import PARTS
from pvfc.runtime import Cache
from pvfc.safeio import safe_yaml
from pvfc.safeio.render import clip, quote
from pvfc.scenarios.schema import Scenario

#: largest scenario file read (bytes); a scenario is a few kilobytes
MAX_FILE_BYTES = 10 * 1024**2
#: documents already parsed in this process, by their text: pvfc's safe YAML reader is
#: pure Python (11 ms for a preset, a tenth of a paper run's loop); bounded in number
#: and in size (a preset is ~2 kB)
_PARSED_MAX = 32
_PARSED = Cache(_PARSED_MAX)
_PARSED_TEXT_MAX = 64 * 1024


class ScenarioError(ValueError):
    """Invalid scenario input; the message names every offending key."""


def preset_names() -> list[str]:
    """Names of the packaged presets."""
    root = resources.files("pvfc.scenarios") / "presets"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def preset_text(name: str) -> str:
    """The YAML text of the packaged preset ``name``.

    Parameters
    ----------
    name : str
        A preset's name, without ``.yaml``.

    Returns
    -------
    str

    Raises
    ------
    ScenarioError
        ``name`` is not one of :func:`preset_names` (a name is never a path: ``../x``
        or ``/etc/x`` reads nothing).
    """
    names = preset_names()
    if name not in names:
        raise ScenarioError(f"unknown preset {quote(name)}; available: {', '.join(names)}")
    return (resources.files("pvfc.scenarios") / "presets" / f"{name}.yaml").read_text(
        encoding="utf-8"
    )


def parse_yaml(text: str, where: str) -> Any:
    """``text`` parsed by :func:`pvfc.safeio.safe_yaml.load`; every refusal a :class:`ScenarioError`.

    Parameters
    ----------
    text
        A YAML document (a scenario, a result file's ``scenario`` attribute).
    where
        What to call it in a message (a file name).
    """
    if text in _PARSED:
        return copy.deepcopy(_PARSED[text])  # the caller may change its copy
    try:
        data = safe_yaml.load(text)
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: cannot parse: {clip(str(e))}") from None
    except ValueError as e:  # an integer of more than 4300 digits
        raise ScenarioError(f"{where}: cannot parse: {clip(str(e))}") from None
    except RecursionError:
        raise ScenarioError(f"{where}: cannot parse: nested too deeply") from None
    if len(text) <= _PARSED_TEXT_MAX:
        _PARSED[text] = copy.deepcopy(data)
    return data


def _unicode(s: str, where: str) -> None:
    try:
        s.encode("utf-8")
    except UnicodeEncodeError:
        raise ScenarioError(f"{where}: invalid Unicode (a lone surrogate) in {quote(s)}") from None


def _short(path: str) -> str:
    """A dotted path for a message: its first keys (a deep path is thousands long)."""
    keys = path.split(".") if path else ["(top level)"]
    return ".".join(keys[:6]) + (".…" if len(keys) > 6 else "")


def _check_tree(data: Any, where: str) -> None:
    """Refuse nesting deeper than YAML's limit, more values than its alias limit and
    non-string keys in data of any origin (TOML, a Python mapping), walking iteratively
    so that no depth can overflow."""
    stack = [(data, 0, "")]
    seen = 0
    while stack:
        node, depth, path = stack.pop()
        seen += 1
        if seen > safe_yaml.MAX_NODES:  # shared sub-structures (a bomb built in Python)
            raise ScenarioError(
                f"{where}: {_short(path)}: more than {safe_yaml.MAX_NODES} values in all"
            )
        if depth > safe_yaml.MAX_DEPTH:
            raise ScenarioError(
                f"{where}: {_short(path)}: nested deeper than {safe_yaml.MAX_DEPTH} levels"
            )
        if isinstance(node, dict):
            for k, v in node.items():
                if not isinstance(k, str):
                    raise ScenarioError(
                        f"{where}: {path or '(top level)'}: key {quote(k)} is not a string"
                    )
                _unicode(k, where)
                stack.append((v, depth + 1, f"{path}.{k}" if path else k))
        elif isinstance(node, str):
            _unicode(node, where)
        elif isinstance(node, list | tuple):
            stack.extend((v, depth + 1, f"{path}.{i}") for i, v in enumerate(node))


def _toml_reason(e: Exception, text: str) -> str:
    """tomllib's message, with the key named where it is a duplicate (tomllib says only
    "Cannot overwrite a value" and the position)."""
    msg = clip(str(e))
    m = re.search(r"at line ([0-9]+)", msg)
    if "overwrite" in msg and m:
        lines = text.splitlines()
        n = int(m.group(1))
        if 0 < n <= len(lines) and "=" in lines[n - 1]:
            key = lines[n - 1].split("=", 1)[0].strip()
            return f"duplicate key {quote(key[:100])} (line {n}): {msg}"
    return msg


def read_mapping(source: str | Path) -> dict:
    """The raw mapping of a preset name or a ``.yaml``/``.yml``/``.toml`` file.

    Parameters
    ----------
    source : str or Path
        A preset name, or the path of a ``.yaml``/``.yml``/``.toml``/``.json`` file
        (at most :data:`MAX_FILE_BYTES`).

    Returns
    -------
    dict
        The unvalidated data.

    Raises
    ------
    ScenarioError
        A missing or unreadable file, a file too large, text that does not parse, or a
        top level that is not a mapping.
    """
    try:
        path = Path(source)
        is_file = path.is_file()
    except (ValueError, OSError):  # a NUL in the name, a name too long
        raise ScenarioError(f"not a usable file name: {quote(str(source))}") from None
    suffixed = path.suffix.lower() in (".yaml", ".yml", ".toml", ".json")
    if not is_file and os.path.lexists(path) and (suffixed or str(source) not in preset_names()):
        # there, but not a file a scenario is read from (a preset's name is the preset)
        what = "a folder" if path.is_dir() else "not a regular file (a FIFO, a device, a "\
            "socket or a broken link)"  # fmt: skip
        raise ScenarioError(f"{quote(str(path))} is {what}; a scenario is a YAML or TOML file")
    if suffixed or is_file:
        if not is_file:
            raise ScenarioError(f"scenario file not found: {quote(str(path))}")
        where = quote(str(path))
        try:
            with open(path, "rb") as f:
                raw = f.read(MAX_FILE_BYTES + 1)
        except OSError as e:
            raise ScenarioError(f"{where}: cannot read: {e.strerror or e}") from None
        if len(raw) > MAX_FILE_BYTES:
            raise ScenarioError(f"{where}: larger than {MAX_FILE_BYTES} bytes; not a scenario")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ScenarioError(
                f"{where}: not UTF-8 text (byte {raw[e.start]:#04x} at offset {e.start})"
            ) from None
        if path.suffix.lower() == ".toml":
            try:
                data = tomllib.loads(text)
            except tomllib.TOMLDecodeError as e:
                raise ScenarioError(f"{where}: cannot parse: {_toml_reason(e, text)}") from None
            except RecursionError:
                raise ScenarioError(f"{where}: cannot parse: nested too deeply") from None
        else:
            data = parse_yaml(text, where)
        if data is None:
            raise ScenarioError(f"{where}: the file is empty; a scenario is a mapping of keys")
    else:
        where = quote(str(source))
        data = parse_yaml(preset_text(str(source)), where)
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: a scenario must be a mapping, got {type(data).__name__}")
    _check_tree(data, where)
    return data


def _index(node: list, k: str, done: str, pad: bool = False) -> int:
    """``k`` as an index into the list ``node`` at the path ``done``; with ``pad``, a
    missing item on the way to a key is created (an empty mapping, as are the items
    before it)."""
    where = done or "(top level)"
    if not (k.isascii() and k.isdigit()):
        raise ScenarioError(f"{where} is a list: {quote(k)} is not an index (0 to {len(node)})")
    i = int(k)
    if pad and len(node) <= i < len(node) + 1000:
        node.extend({} for _ in range(i + 1 - len(node)))
    elif i > len(node):
        raise ScenarioError(
            f"{where}.{k}: index out of range; the list has {len(node)} items "
            f"(0 to {len(node) - 1}, or {len(node)} to append)"
        )
    return i


def set_path(data: dict, dotted: str, value: Any) -> None:
    """Set ``a.b.c = value`` in a nested mapping, creating what is missing.

    List items are addressed by index (``a.0.b``). A missing or scalar step becomes a
    mapping, or a list where the next key is an index; a missing list item on the way
    to a key becomes a mapping (and so do missing items before it), so that
    ``robots.each.1.I_b=1`` creates ``robots.each: [{}, {I_b: 1}]``. A value itself
    may go one past the end of a list (appended), not further.

    Parameters
    ----------
    data : dict
        The nested mapping, changed in place.
    dotted : str
        The key path, ``.``-separated (``controller.mu``, ``robots.each.1.I_b``).
    value : Any
        The value to set.

    Raises
    ------
    ScenarioError
        An empty key, a non-integer index into a list, an index past the end.
    """
    keys = dotted.split(".")
    if any(k == "" for k in keys):
        raise ScenarioError(f"{quote(dotted)}: empty key in the path")
    node: Any = data
    done = ""
    for k, nxt_key in itertools.pairwise(keys):
        fresh: Any = [] if nxt_key.isascii() and nxt_key.isdigit() else {}
        if isinstance(node, list):
            i = _index(node, k, done, pad=isinstance(fresh, dict))
            if i == len(node):
                node.append(fresh)
            elif not isinstance(node[i], dict | list):
                node[i] = fresh
            node = node[i]
        else:
            nxt = node.get(k)
            if not isinstance(nxt, dict | list):
                nxt = node[k] = fresh
            node = nxt
        done = f"{done}.{k}" if done else k
    last = keys[-1]
    if isinstance(node, list):
        i = _index(node, last, done)
        if i == len(node):
            node.append(value)
        else:
            node[i] = value
    else:
        node[last] = value


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"controller.mu=60"`` → ``("controller.mu", 60)`` (values parsed as YAML).

    Parameters
    ----------
    text : str
        One ``--set`` argument, ``key.path=value``.

    Returns
    -------
    key : str
        The dotted key path, stripped.
    value : Any
        The value parsed as YAML, or the raw text where it is not YAML.

    Raises
    ------
    ScenarioError
        No ``=``, an empty key, or a value past this module's size or nesting limits.
    """
    if "=" not in text:
        raise ScenarioError(f"--set expects key.path=value, got {quote(text)}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set expects key.path=value, got {quote(text)}")
    try:
        value = safe_yaml.load(raw)
    except safe_yaml.AliasBombError as e:
        raise ScenarioError(f"--set {quote(key)}: {clip(str(e))}") from None
    except (yaml.YAMLError, ValueError, RecursionError):
        value = raw  # not YAML: the text itself (a name with a colon, say)
    _check_tree(value, f"--set {quote(key)}")
    return key, value


def format_errors(err: ValidationError) -> str:
    """One line per error: full dotted path, what was wrong, the value given.

    Values are quoted by :func:`pvfc.safeio.render.quote` (bounded length and work: a
    value may be an alias bomb), and at most 20 errors are listed.

    Parameters
    ----------
    err : pydantic.ValidationError
        The validation's error.

    Returns
    -------
    str
        The lines, ``\n``-separated.
    """
    lines = []
    errors = err.errors(include_url=False)
    for e in errors[:20]:
        loc = _strip_union_tags(e["loc"])
        ctx = e.get("ctx") or {}
        kind = e.get("type")
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        show = True
        if kind == "pvfc_unknown_key":
            loc = [*loc, str(ctx.get("key", ""))]
            show = False
        elif kind == "pvfc_strict":
            loc = [*loc, *(str(i) for i in ctx.get("path", []))]
            msg = f"expected {ctx.get('expected')}, got {ctx.get('got')}"
            show = False
        elif kind == "pvfc_key_type":
            show = False
        elif "Unable to extract tag" in msg or kind == "union_tag_not_found":
            tags = ctx.get("expected_tags") or ""
            msg = f"missing key 'type' (one of {tags})" if tags else "missing key 'type'"
        elif kind == "union_tag_invalid":
            # the offending key is the section's type
            loc = [*loc, str(ctx.get("discriminator", "type")).strip("'")]
            msg = f"{quote(ctx.get('tag'))} is not one of {ctx.get('expected_tags', '')}"
            show = False
        path = ".".join(quote(x)[1:-1] if len(x) > 60 else x for x in loc) or "(top level)"
        given = e.get("input")
        if show and not isinstance(given, dict):
            msg = f"{msg} (got {quote(given)})"
        lines.append(f"{path}: {msg}")
    if len(errors) > 20:
        lines.append(f"… and {len(errors) - 20} more errors")
    return "\n".join(lines)


def _discriminator_values(model, seen=None) -> set[str]:
    """Every ``type`` literal of the models reachable from ``model`` (the schema's
    discriminated unions), found by walking the field annotations."""
    seen = set() if seen is None else seen
    out: set[str] = set()
    if model in seen:
        return out
    seen.add(model)

    def walk(tp, member=False):
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            t = tp.model_fields.get("type")
            # only a union member's tag appears in an error's location (``plant.type``
            # names no member: its value ``mujoco`` is also the key ``plant.mujoco``)
            if member and t is not None and typing.get_origin(t.annotation) is typing.Literal:
                out.update(typing.get_args(t.annotation))
            out.update(_discriminator_values(tp, seen))
            return
        union = typing.get_origin(tp) in (typing.Union, types.UnionType)
        for arg in typing.get_args(tp):
            walk(arg, union)

    for f in model.model_fields.values():
        walk(f.annotation)
    return out


def _strip_union_tags(loc) -> list[str]:
    """The location without the parts pydantic adds for union members: the
    discriminator values of the schema's tagged unions (as the registered part types
    make them now) and the labels of plain members (``float``, ``list[float]``). A tag
    follows a field or a list index, never another tag: a field named like a
    discriminator value (``point``) right after a tag (``wall``) is a field."""
    tags = _discriminator_values(Scenario)
    out, prev_tag = [], False
    for x in loc:
        tag = not prev_tag and _is_union_tag(x, tags)
        if not tag:
            out.append(str(x))
        prev_tag = tag
    return out


def _is_union_tag(x, tags: set[str]) -> bool:
    return isinstance(x, str) and (
        x in tags or "[" in x or x in ("float", "int", "str", "bool", "none")
    )


def validate(data: dict) -> Scenario:
    """A :class:`Scenario` from plain data, or a :class:`ScenarioError` naming every key.

    The part types of ``$PVFC_PLUGINS`` and of the ``pvfc.parts`` entry points are
    registered first (:meth:`pvfc.registry.Registry.load_plugins`, once per process).

    Parameters
    ----------
    data : dict
        The scenario as plain data (mapping of a file, with ``--set`` applied).

    Raises
    ------
    ScenarioError
        Invalid data, or a plugin module that cannot be imported; also (a safety
        net) when a validator meets arithmetic it cannot do, or nesting Python cannot
        follow, instead of a traceback.
    """
    # the limits of a file for data from anywhere: pydantic reports a RecursionError of
    # its own on 5000 levels as an "Exception ignored" on stderr
    _check_tree(data, "scenario")
    try:  # the part types of $PVFC_PLUGINS and the entry points, before the first scenario
        PARTS.load_plugins()
    except ImportError as e:
        raise ScenarioError(str(e)) from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(format_errors(e)) from None
    except (ArithmeticError, RecursionError) as e:
        raise ScenarioError(f"invalid scenario: {type(e).__name__}: {clip(str(e))}") from None


def load_scenario(source: str | Path | Scenario, *assignments: str, **overrides) -> Scenario:
    """A validated :class:`Scenario` from a preset name, a file or a scenario.

    Parameters
    ----------
    source
        Preset name (``"paper"``), path to a YAML/TOML file, or a ``Scenario``.
    assignments
        ``"key.path=value"`` strings, as with ``pvfc run --set``.
    overrides
        Keyword overrides; nested keys with ``__`` (``controller__mu=60``) or a
        mapping for a section (``controller={"mu": 60}``, merged into the section;
        a mapping with another ``type`` replaces it).

    Raises
    ------
    ScenarioError
        Naming the key, the value and what is allowed.
    """
    if isinstance(source, Scenario):
        data = source.model_dump(mode="json")
    else:
        data = read_mapping(source)
    data = copy.deepcopy(data)
    types_before = _part_types(data)
    for text in assignments:
        k, v = parse_assignment(text)
        set_path(data, k, v)
    for k, v in overrides.items():
        key = k.replace("__", ".")
        _check_tree(v, key)
        cur = data.get(key)
        if (
            isinstance(v, dict)
            and isinstance(cur, dict)
            and v.get("type", cur.get("type")) == cur.get("type")
        ):
            v = {**cur, **v}
        set_path(data, key, v)
    _switch_types(data, types_before)
    return validate(data)


#: the sections that name a part type, with the type a section without one takes
_TYPED = {"controller": ("controller", "decentralized"), "sensors": ("sensors", "suite"),
          "plant": ("plant", "minimal"), "field": ("reference", "circle")}  # fmt: skip


def _part_types(data) -> dict[str, str]:
    """The ``type`` of each part section that is a mapping (section → type)."""
    out = {}
    for key, (_, default) in _TYPED.items():
        sec = data.get(key) if isinstance(data, dict) else None
        if isinstance(sec, dict):
            out[key] = sec.get("type", default)
    return out


def _switch_types(data: dict, before: dict[str, str]) -> None:
    """After a section's ``type`` was changed (``controller.type``, ``sensors.type``,
    …), drop the old type's own keys (``rho``, ``k_phi``, ``bandwidth``): the keys the
    two types share carry over, the rest does not."""
    for key, new in _part_types(data).items():
        old = before.get(key)
        kind = _TYPED[key][0]
        known = PARTS.names(kind)
        if old is None or new == old or old not in known or new not in known:
            continue
        keep = set(PARTS.part(kind, new).config.model_fields)
        for name in set(PARTS.part(kind, old).config.model_fields) - keep:
            data[key].pop(name, None)


def scenario_yaml(s: Scenario) -> str:
    """The resolved scenario as YAML text (stored in every result).

    Parameters
    ----------
    s : Scenario
        The validated scenario.

    Returns
    -------
    str
        YAML text that :func:`validate` reads back to an equal scenario.
    """
    return safe_yaml.dump(s.model_dump(mode="json"))
