"""The multi-stage online planner (SPEC §10): learned whole-move proposals, exact projection
onto the goal, verification by the OCP's own scoring, ALD refinement from the proposal.

Modules, in the order the data flow: :mod:`~pkmpipe.online.encoding` (a move as features),
:mod:`~pkmpipe.online.proposal` (the learned models), :mod:`~pkmpipe.online.repair` (exact cheap
repairs), :mod:`~pkmpipe.online.planner` (the stages), :mod:`~pkmpipe.online.training` (fitting
on the data set). Exports are lazy.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = [
    "LearnedBatch",
    "MovePlan",
    "MultiStagePlanner",
    "PlanStatus",
    "fit_planner",
    "load_moves",
    "save_planner",
]

_WHERE = {
    "LearnedBatch": "planner",
    "MovePlan": "planner",
    "MultiStagePlanner": "planner",
    "PlanStatus": "planner",
    "fit_planner": "training",
    "load_moves": "training",
    "save_planner": "training",
}

if TYPE_CHECKING:
    from pkmpipe.online.planner import LearnedBatch, MovePlan, MultiStagePlanner, PlanStatus
    from pkmpipe.online.training import fit_planner, load_moves, save_planner


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"pkmpipe.online.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'pkmpipe.online' has no attribute {name!r}")
