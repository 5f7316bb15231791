"""The data set of optimal trajectories (SPEC §6, §9): pairs and splits, table schemas, the stage.

Exports are lazy, so that ``import pkmpipe.dataset`` stays light (no pyarrow, no solver).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pkmpipe.dataset.generate import GenerateReport, generate_dataset
    from pkmpipe.dataset.pairs import draw_pairs, pairs_hash, read_pairs, split_labels
    from pkmpipe.dataset.schema import (
        SAMPLES_SCHEMA,
        TIMINGS_SCHEMA,
        TRAJECTORIES_SCHEMA,
        samples_table,
        trajectory_row,
    )

_EXPORTS = {
    "GenerateReport": "generate",
    "generate_dataset": "generate",
    "draw_pairs": "pairs",
    "pairs_hash": "pairs",
    "read_pairs": "pairs",
    "split_labels": "pairs",
    "SAMPLES_SCHEMA": "schema",
    "TIMINGS_SCHEMA": "schema",
    "TRAJECTORIES_SCHEMA": "schema",
    "samples_table": "schema",
    "trajectory_row": "schema",
}

__all__ = [
    "SAMPLES_SCHEMA",
    "TIMINGS_SCHEMA",
    "TRAJECTORIES_SCHEMA",
    "GenerateReport",
    "draw_pairs",
    "generate_dataset",
    "pairs_hash",
    "read_pairs",
    "samples_table",
    "split_labels",
    "trajectory_row",
]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"pkmpipe.dataset.{_EXPORTS[name]}"), name)
    raise AttributeError(name)
