"""The data set as the learning stages read it (SPEC §6, §9): per split, the inputs and
outputs of the converged trajectories, from bytes checked against the data set's manifest.

Names come from the machine (:mod:`pkmpipe.machine.names`): the state (``x, y, xd, yd``), for
``train.inputs = state+goal`` the goal (``xT, yT``), and the outputs (``tau1, tau2, h``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pkmpipe.artifacts import MANIFEST, check_upstream, read_output_table

__all__ = [
    "SPLITS",
    "SplitData",
    "TrainingData",
    "input_names",
    "load_training_data",
    "output_names",
]
from pkmpipe.config import Config
from pkmpipe.dataset.pairs import SPLITS
from pkmpipe.exceptions import ArtifactError, DataError
from pkmpipe.machine import names as qn
from pkmpipe.run_layout import DATASET, GENERATE_CMD, SAMPLES, TRAJECTORIES

CONVERGED = "converged"


def input_names(config: Config) -> tuple[str, ...]:
    """The model's input columns for ``train.inputs``, from the machine: the state
    (``x, y, xd, yd``), and for ``state+goal`` the goal (``xT, yT``)."""
    machine = config.machine
    if config.train.inputs == "state+goal":
        return qn.state_goal_inputs(machine)
    return qn.state_inputs(machine)


def output_names(config: Config) -> tuple[str, ...]:
    """The model's outputs: the machine's actuator forces and the period (``tau1, tau2, h``)."""
    return qn.model_outputs(config.machine)


# --- the data ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SplitData:
    """One split's rows, physical units: ``X`` (n, d) inputs, ``Y`` (n, n_act + 1) outputs
    (the forces, ``h`` in s); ``traj_id`` (n,) and ``k`` (n,) identify each row."""

    X: np.ndarray
    Y: np.ndarray
    traj_id: np.ndarray
    k: np.ndarray

    @property
    def n(self) -> int:
        return int(self.X.shape[0])


@dataclass(frozen=True)
class TrainingData:
    """The learning data of a run directory, per split (converged trajectories only).

    Attributes
    ----------
    input_names, output_names : tuple of str
        Columns of ``X`` and ``Y``.
    splits : mapping
        ``train``, ``test``, ``check`` → :class:`SplitData` (a split may have no rows).
    n_trajectories : mapping
        Converged trajectories per split, and ``excluded``: those not converged.
    dataset_hashes : mapping
        ``dataset/<file>`` → SHA-256 of the files read (checked against their manifest).
    """

    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    splits: Mapping[str, SplitData]
    n_trajectories: Mapping[str, int]
    dataset_hashes: Mapping[str, str]

    @property
    def train(self) -> SplitData:
        return self.splits["train"]

    @property
    def test(self) -> SplitData:
        return self.splits["test"]

    @property
    def check(self) -> SplitData:
        return self.splits["check"]

    def bounds(self) -> np.ndarray:
        """Training-split minima (row 0) and maxima (row 1) of ``[X, Y]``, shape (2, d + m)."""
        Z = np.hstack([self.train.X, self.train.Y])
        return np.stack([Z.min(axis=0), Z.max(axis=0)])


def load_training_data(run_dir: Path | str, config: Config) -> TrainingData:
    """Read ``DIR/dataset/`` into per-split input and output arrays.

    Inputs per ``train.inputs`` (:func:`input_names`): ``state`` = the pose and its rates
    (``x, y, xd, yd``); ``state+goal`` adds the trajectory's goal (``xT, yT``, joined from
    ``trajectories.parquet``). Outputs: the actuator forces and ``h`` (:func:`output_names`).
    Rows of trajectories whose status is not ``converged`` are left out; the split is the
    ``split`` column (by trajectory).

    Raises
    ------
    ArtifactError
        ``DIR/dataset`` or its manifest is missing, or a file changed since it was written.
    DataError
        A table lacks a column, a converged row holds NaN, or the training split is empty.
    """
    manifest = check_upstream(run_dir, DATASET, GENERATE_CMD)
    directory = Path(run_dir) / DATASET
    hashes: dict[str, str] = {}
    for name in (SAMPLES, TRAJECTORIES):
        entry = manifest["outputs"].get(name)
        if entry is None:
            raise ArtifactError(
                f"{directory / MANIFEST} does not list {name}: run `{GENERATE_CMD} --force`"
            )
        hashes[f"{DATASET}/{name}"] = str(entry["sha256"])

    names = input_names(config)
    outputs = output_names(config)
    state = qn.state_inputs(config.machine)
    goal_cols = list(qn.goal_names(config.machine))
    sample_cols = ["traj_id", "k", "split", *(c for c in names if c in state), *outputs]
    traj_cols = ["traj_id", "split", "status", *goal_cols]
    samples = _read_columns(directory, manifest, SAMPLES, sample_cols)
    trajs = _read_columns(directory, manifest, TRAJECTORIES, traj_cols)

    t_id = np.asarray(trajs["traj_id"], dtype=np.int64)
    if t_id.size == 0:
        raise DataError(f"{directory / TRAJECTORIES} has no rows: run `{GENERATE_CMD}`")
    order = np.argsort(t_id, kind="stable")
    t_id = t_id[order]
    if t_id.size and np.any(np.diff(t_id) == 0):
        raise DataError(f"{directory / TRAJECTORIES}: traj_id values are not unique")
    t_status = np.asarray(trajs["status"], dtype=object)[order]
    t_split = np.asarray(trajs["split"], dtype=object)[order]
    goal = np.column_stack([np.asarray(trajs[c], float) for c in goal_cols])[order]

    s_id = np.asarray(samples["traj_id"], dtype=np.int64)
    pos = np.searchsorted(t_id, s_id)
    known = (pos < t_id.size) & (t_id[np.minimum(pos, t_id.size - 1)] == s_id)
    if not np.all(known):
        missing = int(s_id[~known][0])
        raise DataError(f"{directory / SAMPLES}: traj_id {missing} has no row in {TRAJECTORIES}")
    s_split = np.asarray(samples["split"], dtype=object)
    if np.any(s_split != t_split[pos]):
        bad = int(s_id[s_split != t_split[pos]][0])
        raise DataError(
            f"{directory}: trajectory {bad} has a different split in {SAMPLES} and {TRAJECTORIES}"
        )
    keep = t_status[pos] == CONVERGED

    columns = {c: np.asarray(samples[c], dtype=np.float64) for c in sample_cols[3:]}
    for j, c in enumerate(goal_cols):
        columns[c] = goal[pos, j]
    X_all = np.column_stack([columns[c] for c in names])
    Y_all = np.column_stack([columns[c] for c in outputs])
    finite = np.isfinite(X_all).all(axis=1) & np.isfinite(Y_all).all(axis=1)
    if np.any(keep & ~finite):
        bad = int(s_id[keep & ~finite][0])
        raise DataError(
            f"{directory / SAMPLES}: converged trajectory {bad} holds NaN or infinite values"
        )
    k_all = np.asarray(samples["k"], dtype=np.int64)

    splits: dict[str, SplitData] = {}
    counts: dict[str, int] = {}
    for split in SPLITS:
        rows = keep & (s_split == split)
        splits[split] = SplitData(X_all[rows], Y_all[rows], s_id[rows], k_all[rows])
        counts[split] = int(np.sum((t_status == CONVERGED) & (t_split == split)))
    counts["excluded"] = int(np.sum(t_status != CONVERGED))
    unknown = sorted(set(t_split.tolist()) - set(SPLITS))
    if unknown:
        raise DataError(
            f"{directory / TRAJECTORIES}: split values {unknown} are not allowed; "
            f"allowed: {', '.join(SPLITS)}"
        )
    if splits["train"].n == 0:
        raise DataError(
            f"{directory}: the training split has no converged trajectory "
            f"({counts['excluded']} of {t_id.size} did not converge)"
        )
    return TrainingData(names, outputs, splits, counts, hashes)


def _read_columns(
    directory: Path, manifest: Mapping[str, Any], name: str, columns: list[str]
) -> dict[str, Any]:
    """Columns of a data-set table, from bytes checked against the data set's manifest."""
    table = read_output_table(directory, manifest, name, GENERATE_CMD, columns)
    return {c: table.column(c).to_numpy(zero_copy_only=False) for c in columns}
