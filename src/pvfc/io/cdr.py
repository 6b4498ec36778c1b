"""CDR encoding of ROS 2 messages by columns: one message layout, all samples at once.

A topic's messages differ only in their numbers: the strings (frame ids, joint names)
and the sequences' lengths are the same in every sample, so the byte layout is too.
:func:`encode_columns` walks the message definition (:data:`pvfc.io.ros2_msgs.DEFINITIONS`)
once, placing each field as plain CDR does (little endian, XCDR1: each primitive
aligned to its size counted from after the 4-byte encapsulation header; a string as
its ``uint32`` length with the terminating NUL, its bytes and the NUL; a sequence as its
``uint32`` count and its elements), and writes every sample's values into their column
of a ``(K, size)`` byte array with NumPy. The bytes are those of mcap-ros2-support's
encoder for the same message (a test re-encodes every message of a file with it and
compares), at about 1 µs instead of 0.3 ms a message.

A message is a mapping of field names to values; a value is a number, a ``(K,)`` array
(one value per sample), a string, a list (a sequence or fixed array: its elements), or
a mapping (a nested message); a missing field is zero, empty or its type's zero message.
"""

from __future__ import annotations

import numpy as np

from pvfc.io.ros2_msgs import DEFINITIONS

__all__ = ["encode_columns"]

#: CDR_LE encapsulation: representation id 0x0001, options 0
HEADER = b"\x00\x01\x00\x00"

_PRIMITIVES = {
    "bool": "u1", "byte": "u1", "char": "u1", "uint8": "u1", "int8": "i1",
    "int16": "<i2", "uint16": "<u2", "int32": "<i4", "uint32": "<u4",
    "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8",
}  # fmt: skip


def _fields(datatype: str) -> list[tuple[str, str, str]]:
    """``(base type, array suffix, name)`` of each field (constants left out)."""
    out = []
    for line in DEFINITIONS[datatype].splitlines():
        typ, name = line.split(" ", 1)
        if "=" in name:
            continue
        base, _, arr = typ.partition("[")
        out.append((base, "[" + arr if arr else "", name))
    return out


class _Layout:
    """The byte layout of one message, built field by field, with each field's values."""

    def __init__(self, K: int):
        self.K = K
        self.size = 0  # bytes after the encapsulation header
        self.parts: list[tuple[int, np.ndarray]] = []  # (offset, (K, n) or (n,) uint8)

    def align(self, n: int) -> None:
        self.size += (-self.size) % n

    def primitive(self, kind: str, value) -> None:
        dt = np.dtype(_PRIMITIVES[kind])
        self.align(dt.itemsize)
        v = np.asarray(0 if value is None else value)
        if kind == "bool":
            v = v.astype(bool)
        col = v.astype(dt)
        if col.ndim == 0:
            raw = np.frombuffer(col.tobytes(), np.uint8)
        else:
            if col.shape != (self.K,):
                raise ValueError(f"a column of {col.shape[0]} values for {self.K} samples")
            raw = np.ascontiguousarray(col).view(np.uint8).reshape(self.K, dt.itemsize)
        self.parts.append((self.size, raw))
        self.size += dt.itemsize

    def string(self, value) -> None:
        data = ("" if value is None else str(value)).encode("utf-8") + b"\0"
        self.primitive("uint32", len(data))
        self.parts.append((self.size, np.frombuffer(data, np.uint8)))
        self.size += len(data)

    def message(self, datatype: str, msg) -> None:
        msg = msg or {}
        for base, arr, name in _fields(datatype):
            value = msg.get(name) if isinstance(msg, dict) else None
            if not arr:
                self.element(base, value)
                continue
            items = list(value) if value is not None else []
            if arr == "[]":
                self.primitive("uint32", len(items))
            else:  # a fixed array: its declared number of elements, zeros where missing
                n = int(arr[1:-1])
                items = (items + [None] * n)[:n]
            for item in items:
                self.element(base, item)

    def element(self, base: str, value) -> None:
        if base in _PRIMITIVES:
            self.primitive(base, value)
        elif base in ("string", "wstring"):
            self.string(value)
        else:
            self.message(base, value)

    def bytes(self) -> np.ndarray:
        out = np.zeros((self.K, len(HEADER) + self.size), np.uint8)
        out[:, : len(HEADER)] = np.frombuffer(HEADER, np.uint8)
        for off, raw in self.parts:
            start = len(HEADER) + off
            out[:, start : start + raw.shape[-1]] = raw
        return out


def encode_columns(datatype: str, message: dict, n: int) -> np.ndarray:
    """The CDR bytes of ``n`` samples of one message layout.

    Parameters
    ----------
    datatype : str
        ``pkg/Type``, a key of :data:`pvfc.io.ros2_msgs.DEFINITIONS`.
    message : dict
        Field → value (see the module's docstring): numbers and strings are the same
        in every sample, ``(n,)`` arrays give each sample's value.
    n : int
        Number of samples.

    Returns
    -------
    (n, size) ndarray of uint8
        Row ``k``: the encapsulation header and the CDR encoding of sample ``k``.

    Raises
    ------
    ValueError
        A column whose length is not ``n``.
    """
    lay = _Layout(n)
    lay.message(datatype, message)
    return lay.bytes()
