"""Velocity fields (MODEL.md §2)."""

from pvfc.fields.base import FieldBase, FunctionField, VelocityField, as_field
from pvfc.fields.check import FieldReport, check_field
from pvfc.fields.circle import CircleField
from pvfc.fields.levelset import LevelSetField, ellipse_field

__all__ = [
    "CircleField",
    "FieldBase",
    "FieldReport",
    "FunctionField",
    "LevelSetField",
    "VelocityField",
    "as_field",
    "check_field",
    "ellipse_field",
]
