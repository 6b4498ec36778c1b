"""Common behaviour of every scenario model: no unknown keys, ``_deg`` angles, and one
validation layer for every number the schema holds.

Numbers are checked here, once for all models, rather than field by field:

* every float is finite (``allow_inf_nan=False``): NaN silently disables a comparison
  (a wall at ``y = nan`` is never touched) and ±inf overflows sizes and times; no field
  gives them a meaning (an absent limit is ``null``);
* a float accepts an integer (``mu: 60``) but neither a boolean (``mu: true``) nor a
  string (``mu: "60"``): pydantic's lax mode would read both as numbers;
* an integer accepts an integral float (``n: 4.0``, ``seed: 1e3``) but no boolean, no
  string, and nothing outside the signed 64-bit range (what the engine and the result
  files hold: ``seed: 1e29`` is an error here, not an ``OverflowError`` in the run);
* a boolean accepts only ``true``/``false`` (not ``1`` nor ``"no"``).

These rules follow the annotations, inside lists, tuples and unions too
(``disturbances.0.point``, ``controller.rho``, ``initial.object.phi: float | "desired"``).
"""

from __future__ import annotations

import difflib
import math
import numbers
import types
import typing
from typing import Any, ClassVar, Literal, Union

from pydantic import BaseModel, ConfigDict, model_validator
from pydantic_core import PydanticCustomError

from pvfc.safeio.render import quote

#: the range of every integer of a scenario (signed 64 bit)
INT_MIN, INT_MAX = -(2**63), 2**63 - 1


def _deg_to_rad(value):
    # one level only (a number or a list of numbers): anything else is left for the
    # schema to reject, and a walk into an unknown structure is never started
    if isinstance(value, list | tuple):
        return [math.radians(v) if _is_real(v) and math.isfinite(v) else v for v in value]
    if _is_real(value) and math.isfinite(value):
        return math.radians(value)
    return value


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


# -- the strict-number check ------------------------------------------------------------
_OK, _REJECT, _OBJECT = 0, 1, 2  # acceptable / pydantic rejects it anyway / coerced: refuse


class _Verdict(typing.NamedTuple):
    kind: int
    expected: str = ""
    sub: tuple[int, ...] = ()  # where inside a list or tuple
    value: Any = None


def _describe(tp: Any) -> str:
    tp = _strip(tp)
    origin = typing.get_origin(tp)
    if tp is float:
        return "a valid number"
    if tp is int:
        return "a valid integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if tp is type(None):
        return "null"
    if origin is Literal:
        return " or ".join(repr(a) for a in typing.get_args(tp))
    if origin in (list, tuple):
        return "a list"
    if origin in (Union, types.UnionType):
        return " or ".join(dict.fromkeys(_describe(a) for a in typing.get_args(tp)))
    return "a mapping"


def _strip(tp: Any) -> Any:
    while typing.get_origin(tp) is typing.Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _verdict(tp: Any, v: Any) -> _Verdict:
    """Whether ``v`` may stand where the annotation ``tp`` is (see the module docstring)."""
    tp = _strip(tp)
    origin = typing.get_origin(tp)
    if tp is float:
        return _Verdict(_OK) if _is_real(v) else _Verdict(_OBJECT, "a valid number", (), v)
    if tp is int:
        if isinstance(v, bool) or not (
            isinstance(v, numbers.Integral) or (isinstance(v, float) and v.is_integer())
        ):
            kind = _REJECT if isinstance(v, float) else _OBJECT  # 2.5: pydantic says why
            return _Verdict(kind, "a valid integer", (), v)
        if not INT_MIN <= int(v) <= INT_MAX:
            return _Verdict(_OBJECT, "a valid integer between -2**63 and 2**63 - 1", (), v)
        return _Verdict(_OK)
    if tp is bool:
        return _Verdict(_OK) if isinstance(v, bool) else _Verdict(_OBJECT, "true or false", (), v)
    if origin in (Union, types.UnionType):
        verdicts = [_verdict(a, v) for a in typing.get_args(tp)]
        if any(x.kind == _OK for x in verdicts):
            return _Verdict(_OK)
        inner = [x for x in verdicts if x.kind == _OBJECT and x.sub]
        if inner:  # the right shape with a wrong item: name the item
            return inner[0]
        if any(x.kind == _OBJECT for x in verdicts):
            return _Verdict(_OBJECT, _describe(tp), (), v)
        return _Verdict(_REJECT)
    if origin in (list, tuple):
        if not isinstance(v, list | tuple):
            return _Verdict(_REJECT, "a list")
        args = typing.get_args(tp)
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [args[0]] * len(v)
        elif len(args) == len(v):
            items = list(args)
        else:
            return _Verdict(_REJECT)  # wrong length: pydantic says so
        worst = _Verdict(_OK)
        for i, (a, x) in enumerate(zip(items, v, strict=True)):
            r = _verdict(a, x)
            if r.kind == _OBJECT:
                return r._replace(sub=(i, *r.sub))
            if r.kind == _REJECT:
                worst = r
        return worst
    if tp is str:
        if not isinstance(v, str):
            return _Verdict(_REJECT, "a string")
        try:
            v.encode("utf-8")  # a lone surrogate cannot be written to any file
        except UnicodeEncodeError:
            return _Verdict(_OBJECT, "valid Unicode text", (), v)
        return _Verdict(_OK)
    if tp is type(None):
        return _Verdict(_OK) if v is None else _Verdict(_REJECT, "null")
    if origin is Literal:
        ok = any(type(v) is type(a) and v == a for a in typing.get_args(tp))
        return _Verdict(_OK) if ok else _Verdict(_REJECT, _describe(tp))
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return _Verdict(_OK) if isinstance(v, dict | BaseModel) else _Verdict(_REJECT, "a mapping")
    return _Verdict(_OK)  # a type this layer does not know: pydantic alone decides


class Model(BaseModel):
    """Strict base model: ``extra="forbid"`` with a did-you-mean hint, ``_deg`` keys,
    finite and strictly typed numbers (see the module docstring)."""

    model_config = ConfigDict(
        extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False
    )

    #: names of fields that hold angles (radians) and accept a ``_deg`` twin
    ANGLES: ClassVar[tuple[str, ...]] = ()

    @model_validator(mode="before")
    @classmethod
    def _keys(cls, data: Any):
        if not isinstance(data, dict):
            return data
        for key in data:
            if not isinstance(key, str):
                raise PydanticCustomError(
                    "pvfc_key_type", "key {key} is not a string", {"key": quote(key)}
                )
        data = dict(data)
        fields = set(cls.model_fields)
        for key in list(data):
            if key.endswith("_deg") and key[:-4] in cls.ANGLES:
                base = key[:-4]
                if base in data:
                    raise ValueError(f"give {base!r} or {key!r}, not both")
                data[base] = _deg_to_rad(data.pop(key))
        for key in data:
            if key not in fields:
                names = sorted(fields | {f"{a}_deg" for a in cls.ANGLES})
                # difflib is quadratic in the length: no hint for a long key
                hint = difflib.get_close_matches(key, names, n=1) if len(key) <= 64 else []
                tip = f"; did you mean {hint[0]!r}?" if hint else ""
                allowed = ", ".join(sorted(fields))
                raise PydanticCustomError(
                    "pvfc_unknown_key",
                    "unknown key {shown}{tip} (allowed: {allowed})",
                    {"key": quote(key)[1:-1], "shown": quote(key), "tip": tip, "allowed": allowed},
                )
        # here rather than in a field validator: pydantic allows none on a union's tag
        for key, value in data.items():
            r = _verdict(cls.model_fields[key].annotation, value)
            if r.kind == _OBJECT:
                path = [key, *r.sub]
                raise PydanticCustomError(
                    "pvfc_strict",
                    "{where}: expected {expected}, got {got}",
                    {
                        "where": ".".join(map(str, path)),
                        "path": path,
                        "expected": r.expected,
                        "got": quote(r.value),
                    },
                )
        return data
