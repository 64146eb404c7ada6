"""The plant models by name (:data:`MODELS`) and :func:`make_plant`, which builds one from its parameters."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

from pvq_nodes.core.inverter_model import DetailedPlant, DetailedPlantParams
from pvq_nodes.core.inverter_reduced import ReducedPlant, ReducedPlantParams
from pvq_nodes.core.plant import Plant, PlantParameterError
from pvq_nodes.core.pv_array import PvArray

MODELS = ("detailed", "reduced")


def make_plant(model: str = "detailed", *, array: PvArray | None = None, ac_only: bool = False,
               **params: Any) -> Plant:
    """A plant of the named model with the given parameters (fields of :class:`DetailedPlantParams` or
    :class:`~pvq_nodes.core.inverter_reduced.ReducedPlantParams`); ``ac_only``: a reduced plant without an
    array model, driven by its AC output alone.

    :raises PlantParameterError: unknown model or parameter, or a parameter out of range.
    """
    classes = {"detailed": (DetailedPlant, DetailedPlantParams), "reduced": (ReducedPlant, ReducedPlantParams)}
    if model not in classes:
        raise PlantParameterError(f"model={model!r} is not one of {', '.join(MODELS)}")
    plant_cls, params_cls = classes[model]
    known = {f.name for f in fields(params_cls)}
    unknown = sorted(set(params) - known)
    if unknown:
        raise PlantParameterError(f"unknown parameter(s) {', '.join(unknown)} for model {model!r}; "
                                  f"known: {', '.join(sorted(known))}")
    if ac_only:
        if model != "reduced":
            raise PlantParameterError(f"ac_only needs model 'reduced' (the {model} model drives a PV array)")
        return ReducedPlant(ReducedPlantParams(**params), ac_only=True)
    return plant_cls(params_cls(**params), array=array)
