"""Columns and types of the data set's tables (SPEC §9), and their rows from a planner result.

``samples``: one row per trajectory and sample ``k = 0 … N-1``; ``trajectories``: one row per
trajectory; ``timings``: wall-clock per trajectory (not data: it varies from run to run).
``pkm plan --out`` writes :func:`samples_table` of its one trajectory. Column names come from
the machine (:mod:`pkmpipe.machine.names`); :data:`SAMPLES_SCHEMA` and
:data:`TRAJECTORIES_SCHEMA` are the paper's machine's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
import pyarrow as pa

from pkmpipe.machine import names
from pkmpipe.machine.base import Machine
from pkmpipe.machine.biglide import Biglide
from pkmpipe.result import PlanResult, Trajectory


class HasTrajectory(Protocol):
    """Anything with a :class:`~pkmpipe.result.Trajectory` (an ALD result, an online plan)."""

    @property
    def trajectory(self) -> Trajectory: ...


_F = pa.float64()


def samples_schema(machine: Machine) -> pa.Schema:
    """``traj_id``, ``k``, ``split``, then the float columns of :func:`names.sample_columns`."""
    return pa.schema(
        [
            pa.field("traj_id", pa.int32(), nullable=False),
            pa.field("k", pa.int16(), nullable=False),
            pa.field("split", pa.string(), nullable=False),
            *(pa.field(name, _F) for name in names.sample_columns(machine)),
        ]
    )


def trajectories_schema(machine: Machine) -> pa.Schema:
    """One row per trajectory: its move (:func:`names.pair_columns`), status and figures."""
    return pa.schema(
        [
            pa.field("traj_id", pa.int32(), nullable=False),
            pa.field("split", pa.string(), nullable=False),
            *(pa.field(name, _F) for name in names.pair_columns(machine)),
            pa.field("status", pa.string(), nullable=False),
            *(
                pa.field(name, _F)
                for name in (
                    "cost",
                    "cost_energy",
                    "cost_kinetic",
                    "cost_time",
                    "tf",
                    "max_violation",
                )
            ),
            pa.field("n_outer", pa.int32()),
            pa.field("n_inner", pa.int32()),
        ]
    )


#: The paper's machine's tables.
SAMPLES_SCHEMA = samples_schema(Biglide())
TRAJECTORIES_SCHEMA = trajectories_schema(Biglide())

TIMINGS_SCHEMA = pa.schema(
    [pa.field("traj_id", pa.int32(), nullable=False), pa.field("solve_seconds", _F)]
)

#: ``status`` of a trajectory whose solve raised (no result): its sample values are NaN.
ERROR_STATUS = "error"
STATUSES = ("converged", "max_iter", "infeasible", ERROR_STATUS)


def samples_columns(result: HasTrajectory, machine: Machine) -> dict[str, np.ndarray]:
    """The float64 sample columns of one trajectory, each ``(N,)``, ``k = 0 … N-1``.

    ``t`` cumulative time at ``k`` (s); the pose ``X_k`` and its rates ``Ẋ_k`` (``x, y, xd, yd``);
    the control ``v_k`` (``ax, ay``); the forces ``tau_k^-`` (``tau1, tau2``) and ``tau_k^+``
    (``tau1_end, tau2_end``); ``h`` the period (s); the joints (IK of ``X_k``, ``q1, q2``) and
    their rates ``J Ẋ_k`` (``q1d, q2d``); ``kappa`` the condition number at ``X_k``. Names and
    units from the machine (:mod:`pkmpipe.machine.names`).
    """
    tr = result.trajectory
    N = int(np.shape(tr.h)[0])
    X = np.asarray(tr.X, dtype=float)[:N]
    Xd = np.asarray(tr.Xd, dtype=float)[:N]
    v = np.asarray(tr.v, dtype=float)
    tau0 = np.asarray(tr.tau_start, dtype=float)
    tau1 = np.asarray(tr.tau_end, dtype=float)
    q = np.asarray(machine.inverse_kinematics(X), dtype=float)
    qd = np.asarray(machine.joint_velocity(X, Xd), dtype=float)
    blocks = (
        (machine.task_names, X),
        (machine.velocity_names, Xd),
        (names.acceleration_names(machine), v),
        (machine.actuator_names, tau0),
        (names.end_force_names(machine), tau1),
        (machine.joint_names, q),
        (names.joint_rate_names(machine), qd),
    )
    cols: dict[str, np.ndarray] = {
        names.TIME: np.asarray(tr.t, dtype=float)[:N],
        names.PERIOD: np.asarray(tr.h, dtype=float),
        names.KAPPA: np.asarray(tr.kappa, dtype=float)[:N],
    }
    for keys, values in blocks:
        for i, key in enumerate(keys):
            cols[key] = values[:, i]
    return {key: cols[key] for key in names.sample_columns(machine)}


def samples_table(
    result: HasTrajectory | None,
    traj_id: int,
    split: str,
    machine: Machine,
    N: int | None = None,
) -> pa.Table:
    """The ``samples`` rows (:func:`samples_schema`) of one trajectory, ``k = 0 … N-1``.

    ``result=None`` (the solve raised) gives ``N`` rows of NaN, so every trajectory has its rows
    whatever its status; ``N`` is then required.
    """
    schema = samples_schema(machine)
    if result is None:
        if N is None:
            raise ValueError("samples_table(None, …) needs N, the number of samples")
        cols = {f.name: np.full(N, np.nan) for f in schema if f.type == _F}
    else:
        cols = samples_columns(result, machine)
        N = len(cols["h"])
    data: dict[str, Any] = {
        "traj_id": np.full(N, traj_id, dtype=np.int32),
        "k": np.arange(N, dtype=np.int16),
        "split": [split] * N,
        **cols,
    }
    return pa.Table.from_pydict(data, schema=schema)


def trajectory_row(
    result: PlanResult | None,
    traj_id: int,
    split: str,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    machine: Machine,
) -> dict[str, Any]:
    """The ``trajectories`` row (:func:`trajectories_schema`) of one trajectory, as a dict of
    Python scalars. ``result=None`` (the solve raised): status ``error``, NaN figures, 0 iterations.
    ``machine`` names the move's columns.
    """
    row: dict[str, Any] = {"traj_id": int(traj_id), "split": split}
    pose = names.pair_columns(machine)
    for key, value in zip(pose, (*start, *goal), strict=True):
        row[key] = float(value)
    if result is None:
        row.update(
            status=ERROR_STATUS,
            cost=math.nan,
            cost_energy=math.nan,
            cost_kinetic=math.nan,
            cost_time=math.nan,
            tf=math.nan,
            max_violation=math.nan,
            n_outer=0,
            n_inner=0,
        )
    else:
        row.update(
            status=result.status.value,
            cost=float(result.cost),
            cost_energy=float(result.cost_energy),
            cost_kinetic=float(result.cost_kinetic),
            cost_time=float(result.cost_time),
            tf=float(result.travel_time),
            max_violation=float(result.max_violation),
            n_outer=int(result.n_outer),
            n_inner=int(result.n_inner),
        )
    return row


def trajectories_table(rows: Sequence[Mapping[str, Any]], machine: Machine) -> pa.Table:
    """A ``trajectories`` table (:func:`trajectories_schema`) from :func:`trajectory_row` dicts."""
    schema = trajectories_schema(machine)
    return pa.Table.from_pylist([dict(r) for r in rows], schema=schema)


def timings_table(traj_ids: Sequence[int], solve_seconds: Sequence[float]) -> pa.Table:
    """The ``timings`` table (:data:`TIMINGS_SCHEMA`)."""
    return pa.Table.from_pydict(
        {
            "traj_id": np.asarray(traj_ids, dtype=np.int32),
            "solve_seconds": np.asarray(solve_seconds, dtype=float),
        },
        schema=TIMINGS_SCHEMA,
    )


def check_schema(table: pa.Table, schema: pa.Schema, name: str) -> None:
    """Raise :class:`~pkmpipe.exceptions.DataError` unless ``table`` has exactly the columns
    and types of ``schema`` (metadata aside)."""
    from pkmpipe.exceptions import DataError

    if not table.schema.remove_metadata().equals(schema.remove_metadata()):
        raise DataError(
            f"{name}: columns {table.schema.names} / types "
            f"{[str(t) for t in table.schema.types]} differ from the expected "
            f"{schema.names} / {[str(t) for t in schema.types]}"
        )
