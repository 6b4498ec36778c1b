"""Velocity fields (MODEL.md §2)."""

from pvfc.fields.base import FieldBase, FunctionField, VelocityField, as_field
from pvfc.fields.check import FieldReport, check_field
from pvfc.fields.circle import CircleField
from pvfc.fields.levelset import LevelSetField, ellipse_field
from pvfc.fields.obstacles import ObstacleField, Superquadric, box_obstacle, circle_obstacle
from pvfc.fields.paths import LineField, PathField, PointField

__all__ = [
    "CircleField",
    "FieldBase",
    "FieldReport",
    "FunctionField",
    "LevelSetField",
    "LineField",
    "ObstacleField",
    "PathField",
    "PointField",
    "Superquadric",
    "VelocityField",
    "as_field",
    "box_obstacle",
    "check_field",
    "circle_obstacle",
    "ellipse_field",
]
