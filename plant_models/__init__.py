"""Plant models: one pure right-hand side per plant, shared by the TP
transformation, the reference simulation and the plant FMU."""

from .base import ParamInfo, PlantModel
from .disturbance import Disturbance
from . import paper27

__all__ = ["PlantModel", "ParamInfo", "Disturbance", "PLANTS", "get_plant", "paper27"]

PLANTS = {paper27.PLANT.name: paper27.PLANT}


def get_plant(name: str) -> PlantModel:
    """The registered plant ``name``."""
    try:
        return PLANTS[name]
    except KeyError:
        raise ValueError(f"unknown plant {name!r}; allowed: {sorted(PLANTS)}") from None
