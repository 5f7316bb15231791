"""Neuro-fuzzy planning (SPEC §7): subtractive clustering, NeFuMOP training, online planner.

Imports are lazy: ``pkmpipe.fuzzy.planner`` (numpy only) must not pull in torch, which the
training module needs.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = [
    "KNNRegressor",
    "MLPRegressor",
    "NeFuMOP",
    "Normalizer",
    "OnlinePlanner",
    "RidgeRegressor",
    "SubtractiveClustering",
    "fit_nefumop",
]

_WHERE = {
    "SubtractiveClustering": "pkmpipe.fuzzy.subclust",
    "NeFuMOP": "pkmpipe.fuzzy.nefumop",
    "Normalizer": "pkmpipe.fuzzy.nefumop",
    "fit_nefumop": "pkmpipe.fuzzy.nefumop",
    "OnlinePlanner": "pkmpipe.fuzzy.planner",
    "MLPRegressor": "pkmpipe.fuzzy.baselines",
    "KNNRegressor": "pkmpipe.fuzzy.baselines",
    "RidgeRegressor": "pkmpipe.fuzzy.baselines",
}

if TYPE_CHECKING:
    from pkmpipe.fuzzy.baselines import KNNRegressor, MLPRegressor, RidgeRegressor
    from pkmpipe.fuzzy.nefumop import NeFuMOP, Normalizer, fit_nefumop
    from pkmpipe.fuzzy.planner import OnlinePlanner
    from pkmpipe.fuzzy.subclust import SubtractiveClustering


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'pkmpipe.fuzzy' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
