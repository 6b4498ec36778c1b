"""Common behaviour of every scenario model: no unknown keys, ``_deg`` angles."""

from __future__ import annotations

import difflib
import math
from typing import Any, ClassVar

from pydantic import BaseModel, ConfigDict, model_validator


def _deg_to_rad(value):
    if isinstance(value, list | tuple):
        return [_deg_to_rad(v) for v in value]
    if isinstance(value, int | float) and not isinstance(value, bool):
        return math.radians(value)
    return value


class Model(BaseModel):
    """Strict base model: ``extra="forbid"`` with a did-you-mean hint, ``_deg`` keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    #: names of fields that hold angles (radians) and accept a ``_deg`` twin
    ANGLES: ClassVar[tuple[str, ...]] = ()

    @model_validator(mode="before")
    @classmethod
    def _keys(cls, data: Any):
        if not isinstance(data, dict):
            return data
        data = dict(data)
        fields = set(cls.model_fields)
        for key in list(data):
            if not isinstance(key, str):
                continue
            if key.endswith("_deg") and key[:-4] in cls.ANGLES:
                base = key[:-4]
                if base in data:
                    raise ValueError(f"give {base!r} or {key!r}, not both")
                data[base] = _deg_to_rad(data.pop(key))
        for key in data:
            if key not in fields:
                names = sorted(fields | {f"{a}_deg" for a in cls.ANGLES})
                hint = difflib.get_close_matches(str(key), names, n=1)
                tip = f"; did you mean {hint[0]!r}?" if hint else ""
                allowed = ", ".join(sorted(fields))
                raise ValueError(f"unknown key {key!r}{tip} (allowed: {allowed})")
        return data
