"""An independent re-check of a planned trajectory: the constraints of SPEC §4 evaluated again from
the periods and accelerations alone, in numpy, with the machine's own numpy functions.

Nothing of the solver's transcription (:mod:`pkmpipe.ocp.transcription`, torch) is used: the
exact rollout, the forces at both ends of every period (``machine.decoupling_force``), the
condition number (``machine.condition_number``; where the machine distinguishes assembly modes,
its signed ``1/kappa``), the workspace box, the axis limits, the periods, the travel time and
the final state are computed here again. Violations are scaled like the solver's (each by its
limit) so that a figure of 1e-6 means 1e-6 of a limit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.machine.base import Machine


@dataclass(frozen=True)
class Recheck:
    """Worst scaled violation per constraint kind, and the worst of all (``max_violation``).

    ``kappa_max_seen``: the largest condition number over the samples ``1 … N-1``;
    ``conditioning_active``: whether the conditioning limit binds there (within ``tol``).
    """

    violations: dict[str, float]
    kappa_max_seen: float
    conditioning_active: bool

    @property
    def max_violation(self) -> float:
        return max(self.violations.values())


def rollout(
    X0: np.ndarray, Xd0: np.ndarray, h: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The exact rollout of ``Ẍ = v`` held over each period: ``X``, ``Ẋ`` ``(N+1, d)``."""
    N, d = v.shape
    X, Xd = np.empty((N + 1, d)), np.empty((N + 1, d))
    X[0], Xd[0] = X0, Xd0
    for k in range(N):
        X[k + 1] = X[k] + h[k] * Xd[k] + 0.5 * h[k] ** 2 * v[k]
        Xd[k + 1] = Xd[k] + h[k] * v[k]
    return X, Xd


def signed_inverse_kappa(machine: Machine, X: np.ndarray) -> np.ndarray:
    """Signed ``1/kappa`` where the machine defines it (``inverse_condition_number``), else
    ``1/kappa``: at least ``1/kappa_max`` in the admissible region."""
    inverse = getattr(machine, "inverse_condition_number", None)
    if inverse is not None:
        return np.asarray(inverse(X), dtype=float)
    return 1.0 / np.asarray(machine.condition_number(X), dtype=float)


def recheck(
    config: Config,
    start: Sequence[float],
    goal: Sequence[float],
    h: np.ndarray,
    v: np.ndarray,
    passages: Sequence[Sequence[float]] = (),
    passage_indices: Sequence[int] = (),
    energy_only: bool = False,
    tol: float = 1e-5,
) -> Recheck:
    """Re-check the trajectory ``(h, v)`` (``(N,)`` s, ``(N, d)``) from rest at ``start`` to
    ``goal`` against ``config``'s constraints (see the module docstring)."""
    machine, lim, ws = config.machine, config.limits, config.workspace
    h, v = np.asarray(h, dtype=float), np.asarray(v, dtype=float)
    N, d = v.shape
    X, Xd = rollout(np.asarray(start, dtype=float), np.zeros(d), h, v)
    with np.errstate(all="ignore"):  # out of reach: NaN forces, counted as violations below
        tau0 = np.asarray(machine.decoupling_force(X[:-1], Xd[:-1], v), dtype=float)
        tau1 = np.asarray(machine.decoupling_force(X[1:], Xd[1:], v), dtype=float)
        s = signed_inverse_kappa(machine, X[1:N])
        kappa = np.asarray(machine.condition_number(X[1:N]), dtype=float)
    tau = np.concatenate([tau0, tau1])
    tmax, tmin = np.asarray(lim.tau_max), np.asarray(lim.tau_min)
    vmax = np.asarray(lim.velocity_limits(machine))
    amax = np.asarray(lim.acceleration_limits(machine))
    lo, hi = np.asarray(ws.lower), np.asarray(ws.upper)
    half = 0.5 * (hi - lo)  # the solver's scale of the box rows
    inner = slice(1, N)

    def worst(*scaled: np.ndarray) -> float:
        values = np.concatenate([np.ravel(v) for v in scaled]) if scaled else np.zeros(0)
        values = np.where(np.isnan(values), np.inf, values)
        return float(max(0.0, values.max())) if values.size else 0.0

    violations = {
        "force": worst((tau - tmax) / tmax, (tmin - tau) / -tmin),
        "velocity": worst((np.abs(Xd[inner]) - vmax) / vmax),
        "acceleration": worst((np.abs(v) - amax) / amax),
        "workspace": worst((X[inner] - hi) / half, (lo - X[inner]) / half),
        # kappa <= kappa_max in the chosen mode: 1/kappa >= 1/kappa_max
        "conditioning": worst(
            1.0 - lim.kappa_max * s, (lim.kappa_min - kappa) / max(lim.kappa_min, 1.0)
        ),
        "travel_time": 0.0 if energy_only else worst(np.array([(h.sum() - lim.T_max) / lim.T_max])),
        "period": 0.0
        if energy_only
        else worst((lim.h_min - h) / lim.h_min, (h - lim.h_max) / lim.h_max),
        "final_state": float(
            np.abs(np.concatenate([X[-1] - np.asarray(goal), Xd[-1] / vmax])).max()
        ),
    }
    if len(passages):
        err = np.hypot.reduce(X[list(passage_indices)] - np.asarray(passages, dtype=float), axis=-1)
        scale = lim.tol_pass if lim.tol_pass > 0.0 else 1.0
        violations["passage"] = worst((err - lim.tol_pass) / scale)
    active = bool(np.any(1.0 - lim.kappa_max * s > -tol))
    seen = float(np.max(np.where(s > 0, kappa, np.inf))) if kappa.size else float("nan")
    return Recheck(violations, seen, active)


@dataclass(frozen=True)
class DatasetRecheck:
    """Every converged trajectory of a data set re-checked (:func:`recheck_dataset`).

    ``n``: trajectories in the data set; ``converged``: those ALD reports converged;
    ``violations``: the re-checked worst scaled violation of each converged one, by
    ``traj_id``; ``passed``: how many of them are within ``tol``.
    """

    n: int
    converged: int
    violations: dict[int, float]
    tol: float

    @property
    def passed(self) -> int:
        return sum(v <= self.tol for v in self.violations.values())

    @property
    def worst(self) -> float:
        return max(self.violations.values(), default=0.0)


def recheck_dataset(run_dir: Any, tol: float = 1e-6) -> DatasetRecheck:
    """Re-check every converged trajectory of ``run_dir``'s data set (``pkm generate``) with
    :func:`recheck`, from its samples' periods ``h`` and accelerations alone, against the
    configuration the data set was made with (its manifest)."""
    from pathlib import Path

    import pyarrow.parquet as pq

    from pkmpipe.artifacts import read_manifest
    from pkmpipe.machine import names
    from pkmpipe.run_layout import DATASET, SAMPLES, TRAJECTORIES

    directory = Path(run_dir) / DATASET
    config = Config.from_dict(read_manifest(directory)["config"])
    machine = config.machine
    trajs = pq.read_table(directory / TRAJECTORIES).to_pydict()
    samples = pq.read_table(directory / SAMPLES).to_pydict()
    ids = np.asarray(samples["traj_id"])
    k = np.asarray(samples["k"])
    h_all = np.asarray(samples[names.PERIOD], dtype=float)
    v_all = np.stack(
        [np.asarray(samples[c], dtype=float) for c in names.acceleration_names(machine)], -1
    )
    starts = np.stack([trajs[c] for c in names.start_names(machine)], -1)
    goals = np.stack([trajs[c] for c in names.goal_names(machine)], -1)
    out: dict[int, float] = {}
    for row, (tid, status) in enumerate(zip(trajs["traj_id"], trajs["status"], strict=True)):
        if status != "converged":
            continue
        rows = np.flatnonzero(ids == tid)
        rows = rows[np.argsort(k[rows])]
        out[int(tid)] = recheck(
            config, starts[row], goals[row], h_all[rows], v_all[rows]
        ).max_violation
    return DatasetRecheck(len(trajs["traj_id"]), len(out), out, tol)
