"""Loading scenarios: packaged presets, YAML and TOML files, dotted overrides."""

from __future__ import annotations

import copy
import tomllib
import types
import typing
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from pvfc.scenarios.schema import CONTROLLER_SPECS, Scenario


class ScenarioError(ValueError):
    """Invalid scenario input; the message names every offending key."""


def preset_names() -> list[str]:
    """Names of the packaged presets."""
    root = resources.files("pvfc.scenarios") / "presets"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".yaml"))


def preset_text(name: str) -> str:
    root = resources.files("pvfc.scenarios") / "presets"
    f = root / f"{name}.yaml"
    if not f.is_file():
        raise ScenarioError(f"unknown preset {name!r}; available: {', '.join(preset_names())}")
    return f.read_text(encoding="utf-8")


def read_mapping(source: str | Path) -> dict:
    """The raw mapping of a preset name or a ``.yaml``/``.yml``/``.toml`` file."""
    path = Path(source)
    if path.suffix.lower() in (".yaml", ".yml", ".toml", ".json") or path.is_file():
        if not path.is_file():
            raise ScenarioError(f"scenario file not found: {str(path)!r}")
        text = path.read_text(encoding="utf-8")
        try:
            if path.suffix.lower() == ".toml":
                data = tomllib.loads(text)
            else:
                data = yaml.safe_load(text)
        except (yaml.YAMLError, tomllib.TOMLDecodeError) as e:
            raise ScenarioError(f"{path}: cannot parse: {e}") from None
        if data is None:
            raise ScenarioError(f"{path}: the file is empty; a scenario is a mapping of keys")
    else:
        data = yaml.safe_load(preset_text(str(source)))
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a mapping, got {type(data).__name__}")
    return data


def set_path(data: dict, dotted: str, value: Any) -> None:
    """Set ``a.b.c = value`` in a nested mapping (list items by index: ``a.0.b``)."""
    keys = dotted.split(".")
    node: Any = data
    for k in keys[:-1]:
        if isinstance(node, list):
            node = node[int(k)]
            continue
        nxt = node.get(k)
        if not isinstance(nxt, dict | list):
            nxt = {}
            node[k] = nxt
        node = nxt
    last = keys[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"controller.mu=60"`` → ``("controller.mu", 60)`` (values parsed as YAML)."""
    if "=" not in text:
        raise ScenarioError(f"--set expects key.path=value, got {text!r}")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key:
        raise ScenarioError(f"--set expects key.path=value, got {text!r}")
    try:
        value = yaml.safe_load(raw)
    except yaml.YAMLError:
        value = raw
    return key, value


def format_errors(err: ValidationError) -> str:
    """One line per error: full dotted path, what was wrong, the value given."""
    lines = []
    for e in err.errors():
        loc = [str(x) for x in e["loc"] if not _is_union_tag(x)]
        msg = e["msg"]
        if msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        if "Unable to extract tag" in msg:
            tags = e.get("ctx", {}).get("expected_tags") or ""
            msg = f"missing key 'type' (one of {tags})" if tags else "missing key 'type'"
        if msg.startswith("unknown key "):
            key = msg.split("'")[1]
            loc = [*loc, key]
        path = ".".join(loc) or "(top level)"
        given = e.get("input")
        show = (
            "" if msg.startswith("unknown key") or isinstance(given, dict) else f" (got {given!r})"
        )
        lines.append(f"{path}: {msg}{show}")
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


#: location parts pydantic adds for union members: the discriminator values of the
#: schema's tagged unions, and the labels of plain members (``float``, ``list[float]``)
_UNION_TAGS = frozenset(_discriminator_values(Scenario))


def _is_union_tag(x) -> bool:
    return isinstance(x, str) and (
        x in _UNION_TAGS or "[" in x or x in ("float", "int", "str", "bool", "none")
    )


def validate(data: dict) -> Scenario:
    try:
        return Scenario.model_validate(data)
    except ValidationError as e:
        raise ScenarioError(format_errors(e)) from None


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
    ctype = _controller_type(data)
    for text in assignments:
        k, v = parse_assignment(text)
        set_path(data, k, v)
    for k, v in overrides.items():
        key = k.replace("__", ".")
        cur = data.get(key)
        if (
            isinstance(v, dict)
            and isinstance(cur, dict)
            and v.get("type", cur.get("type")) == cur.get("type")
        ):
            v = {**cur, **v}
        set_path(data, key, v)
    _switch_controller(data, ctype)
    return validate(data)


def _controller_type(data) -> str | None:
    c = data.get("controller") if isinstance(data, dict) else None
    if isinstance(c, dict):
        return c.get("type", "decentralized")
    return None


def _switch_controller(data: dict, old: str | None) -> None:
    """After ``controller.type`` was changed, drop the old type's own keys (``rho``,
    ``k_phi``, ``bandwidth``): the shared gains carry over, the rest does not."""
    new = _controller_type(data)
    if old is None or new == old:
        return
    if old not in CONTROLLER_SPECS or new not in CONTROLLER_SPECS:
        return
    keep = set(CONTROLLER_SPECS[new].model_fields)
    own = set(CONTROLLER_SPECS[old].model_fields) - keep
    for key in own:
        data["controller"].pop(key, None)


def scenario_yaml(s: Scenario) -> str:
    """The resolved scenario as YAML text (stored in every result)."""
    return yaml.safe_dump(s.model_dump(mode="json"), sort_keys=False)
