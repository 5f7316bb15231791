"""What a planner solve returns: a status, the trajectory, its cost terms and diagnostics."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np


class Status(enum.Enum):
    """Termination status of an ALD solve."""

    CONVERGED = "converged"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"

    @property
    def message(self) -> str:
        return STATUS_MESSAGES[self]


STATUS_MESSAGES = {
    Status.CONVERGED: "optimality and feasibility tolerances met",
    Status.MAX_ITER: "iteration limit reached before the tolerances were met",
    Status.INFEASIBLE: "no feasible point found: constraints stay violated as the penalty grows",
}


@dataclass(frozen=True)
class OuterRecord:
    """One outer (dual) iteration, the columns of the paper's Table II."""

    outer: int
    inner_iterations: int
    cpu_seconds: float
    travel_time: float
    energy: float
    cost: float
    eq_precision: float
    ineq_precision: float
    kkt: float
    mu: float

    def to_dict(self) -> dict[str, Any]:
        """The row as reports write it (``inner`` for the inner iterations)."""
        d = {f: getattr(self, f) for f in self.__dataclass_fields__}
        d.pop("outer")
        return {"outer": self.outer, "inner": d.pop("inner_iterations"), **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> OuterRecord:
        """The inverse of :meth:`to_dict` (``null`` as NaN)."""
        nan = float("nan")
        return cls(
            int(d["outer"]),
            int(d["inner"]),
            *(
                nan if d[k] is None else float(d[k])
                for k in (
                    "cpu_seconds",
                    "travel_time",
                    "energy",
                    "cost",
                    "eq_precision",
                    "ineq_precision",
                    "kkt",
                    "mu",
                )
            ),
        )


@dataclass(frozen=True)
class Trajectory:
    """A discrete trajectory: periods ``h`` (s, ``(N,)``), accelerations ``v`` (m/s², ``(N, 2)``),
    states ``X`` (m) and ``Xd`` (m/s), ``(N+1, 2)``, and forces at both ends of every period
    ``tau_start`` = tau_k^- and ``tau_end`` = tau_k^+ (N, ``(N, 2)``), condition numbers
    ``kappa`` ``(N+1,)``."""

    h: np.ndarray
    v: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    tau_start: np.ndarray
    tau_end: np.ndarray
    kappa: np.ndarray

    @property
    def t(self) -> np.ndarray:
        """Sample times (s), ``(N+1,)``."""
        return np.concatenate([[0.0], np.cumsum(self.h)])

    @property
    def travel_time(self) -> float:
        return float(np.sum(self.h))


@dataclass(frozen=True)
class PlanResult:
    """The result of one ALD solve (never ``None``; a failure is a status).

    ``violations`` maps each constraint kind (``force``, ``velocity``, ``acceleration``,
    ``workspace``, ``conditioning``, ``travel_time``, ``passage``, ``period``, ``final_state``) to
    its worst scaled violation (0 where satisfied; a scaled violation of 1e-3 is 0.1% of the
    limit); ``active`` maps each kind to the number of its constraints active at the solution.
    """

    status: Status
    trajectory: Trajectory
    initial: Trajectory
    cost: float
    cost_energy: float
    cost_kinetic: float
    cost_time: float
    max_violation: float
    violations: dict[str, float]
    active: dict[str, int]
    kkt_residual: float
    n_outer: int
    n_inner: int
    cpu_seconds: float
    history: tuple[OuterRecord, ...] = field(default=())
    passage_errors: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def success(self) -> bool:
        return self.status is Status.CONVERGED

    @property
    def message(self) -> str:
        return self.status.message

    @property
    def travel_time(self) -> float:
        return self.trajectory.travel_time

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (floats, ints, strings, dicts)."""
        return {
            "status": self.status.value,
            "message": self.message,
            "cost": self.cost,
            "cost_energy": self.cost_energy,
            "cost_kinetic": self.cost_kinetic,
            "cost_time": self.cost_time,
            "travel_time": self.travel_time,
            "max_violation": self.max_violation,
            "violations": dict(self.violations),
            "active": dict(self.active),
            "kkt_residual": self.kkt_residual,
            "n_outer": self.n_outer,
            "n_inner": self.n_inner,
            "cpu_seconds": self.cpu_seconds,
            "passage_errors": [float(e) for e in self.passage_errors],
        }
