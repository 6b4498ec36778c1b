"""Plants as loop parts: the minimal-coordinate RK4 plant (MODEL.md §4)."""

from pvfc.plants.minimal import MinimalPlant, MinimalState, PlantParams

__all__ = ["MinimalPlant", "MinimalState", "PlantParams"]
