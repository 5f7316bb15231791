"""Execute moves on a plant with every controller, and summarize (SPEC §11).

:func:`execute_moves` takes moves as arrays, the model's configuration and the plant's machine;
it runs the controllers on the same plant, moves and noise, and returns an
:class:`ExecutionReport`: the executions, their scores, the true-plant ALD optima, and per
controller a :class:`ControllerSummary` against the targets of the issue (final error within
0.1 mm and 1 mm/s, share of saturated periods, cost ratio, re-planning time per sample).
``ExecutionReport.samples_table`` gives the executed samples as one table.

The nominal plan (the plan the re-planning controller starts from and the open loop replays)
is the online planner's (:class:`~pkmpipe.online.planner.MultiStagePlanner`: learned proposal,
projection, verification, ALD refinement where verification fails), or any ``(h, v)`` given.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError
from pkmpipe.execution.baselines import OpenLoop, StepWise, optimum_costs
from pkmpipe.execution.controller import ShrinkingHorizon
from pkmpipe.execution.loop import Controller, Execution, ExecutionScore, run_controller, score
from pkmpipe.execution.plant import Plant, noise_draws
from pkmpipe.machine.base import Machine

if TYPE_CHECKING:
    import pyarrow as pa

    from pkmpipe.fuzzy.planner import OnlinePlanner
    from pkmpipe.online.planner import MultiStagePlanner

#: The controllers, in the order they are reported.
CONTROLLERS = ("replan", "open_loop", "stepwise")
#: Final-state tolerances of the targets: position (m), speed (m/s); with noise, the looser pair.
TOL_POSITION, TOL_SPEED = 1e-4, 1e-3
TOL_POSITION_NOISY, TOL_SPEED_NOISY = 1e-3, 5e-3


@dataclass(frozen=True)
class Nominal:
    """The nominal plan of every move: periods ``h`` ``(B, N)`` (s), accelerations ``v``
    ``(B, N, n)`` (m/s²), the stage and status that produced it, and its cost on the model."""

    h: np.ndarray
    v: np.ndarray
    stage: tuple[str, ...]
    status: tuple[str, ...]
    cost: np.ndarray

    @classmethod
    def of(cls, planner: MultiStagePlanner, starts: np.ndarray, goals: np.ndarray) -> Nominal:
        """The online planner's plans (refined by ALD where the learned plan fails)."""
        plans = planner.plan(starts, goals, refine=True)
        return cls(
            h=np.stack([p.trajectory.h for p in plans]),
            v=np.stack([p.trajectory.v for p in plans]),
            stage=tuple(p.stage for p in plans),
            status=tuple(p.status.value for p in plans),
            cost=np.asarray([p.cost for p in plans], dtype=float),
        )


def _stats(a: np.ndarray) -> dict[str, float]:
    a = np.asarray(a, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": math.nan, "p95": math.nan, "max": math.nan}
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


@dataclass(frozen=True)
class ControllerSummary:
    """One controller's figures over the moves of an :class:`ExecutionReport`.

    ``final_position_error`` (m), ``final_speed`` (m/s), ``worst_saturation`` (fraction of the
    limit) and ``cost_ratio`` (executed cost over the true-plant ALD optimum): median, p95 and
    max over the moves. ``n_within`` counts the moves within ``tol_position`` and
    ``tol_speed`` of the goal at rest; ``saturated_share`` is the share of all periods whose
    commanded force exceeded a limit. ``plan_seconds_per_sample``: the controller's computation
    per sample and move (the batch's time over its size), median and max over the samples.
    """

    controller: str
    n_moves: int
    n_diverged: int
    n_within: int
    tol_position: float
    tol_speed: float
    final_position_error: dict[str, float]
    final_speed: dict[str, float]
    worst_saturation: dict[str, float]
    saturated_share: float
    cost_ratio: dict[str, float]
    travel_time: dict[str, float]
    plan_seconds_per_sample: dict[str, float]

    @property
    def share_within(self) -> float:
        return self.n_within / self.n_moves if self.n_moves else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "controller": self.controller,
            "n_moves": self.n_moves,
            "n_diverged": self.n_diverged,
            "n_within": self.n_within,
            "tol_position": self.tol_position,
            "tol_speed": self.tol_speed,
            "final_position_error": dict(self.final_position_error),
            "final_speed": dict(self.final_speed),
            "worst_saturation": dict(self.worst_saturation),
            "saturated_share": self.saturated_share,
            "cost_ratio": dict(self.cost_ratio),
            "travel_time": dict(self.travel_time),
            "plan_seconds_per_sample": dict(self.plan_seconds_per_sample),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ControllerSummary:
        def floats(x: Mapping[str, Any]) -> dict[str, float]:
            return {k: math.nan if v is None else float(v) for k, v in x.items()}

        return cls(
            d["controller"],
            int(d["n_moves"]),
            int(d["n_diverged"]),
            int(d["n_within"]),
            float(d["tol_position"]),
            float(d["tol_speed"]),
            floats(d["final_position_error"]),
            floats(d["final_speed"]),
            floats(d["worst_saturation"]),
            math.nan if d["saturated_share"] is None else float(d["saturated_share"]),
            floats(d["cost_ratio"]),
            floats(d["travel_time"]),
            floats(d["plan_seconds_per_sample"]),
        )


@dataclass(frozen=True)
class ExecutionReport:
    """Every controller run on one plant and the same moves (see the module docstring).

    ``optimum_cost`` ``(B,)``: the cost of the true-plant ALD optimum of each move, measured as
    the controllers' (:func:`~pkmpipe.execution.baselines.executed_cost`; NaN where not computed
    or not converged); ``executions`` and ``scores`` by controller name.
    """

    config: Config
    plant: Plant
    starts: np.ndarray
    goals: np.ndarray
    nominal: Nominal
    executions: dict[str, Execution]
    scores: dict[str, ExecutionScore]
    optimum_cost: np.ndarray
    optimum_status: tuple[str, ...]
    seed: int
    stepwise_inputs: str | None = None
    summaries: dict[str, ControllerSummary] = field(default_factory=dict)

    @property
    def tolerances(self) -> tuple[float, float]:
        """The targets' final-state tolerances for this plant: position (m), speed (m/s)."""
        if self.plant.force_noise > 0.0 or self.plant.sensor_noise_X or self.plant.sensor_noise_Xd:
            return TOL_POSITION_NOISY, TOL_SPEED_NOISY
        return TOL_POSITION, TOL_SPEED

    def cost_ratio(self, controller: str) -> np.ndarray:
        """Executed cost over the true-plant ALD optimum, ``(B,)``."""
        return self.scores[controller].cost / self.optimum_cost

    def metadata(self) -> dict[str, Any]:
        """What a file of these executions records beside the samples (JSON-ready)."""
        ex = self.config.execute
        return {
            "plant_machine": {k: _plain(v) for k, v in vars(self.plant.machine).items()},
            "model_machine": {k: _plain(v) for k, v in vars(self.config.machine).items()},
            "kp": ex.kp,
            "kd": ex.kd,
            "min_free": ex.min_free,
            "force_noise": self.plant.force_noise,
            "sensor_noise_X": self.plant.sensor_noise_X,
            "sensor_noise_Xd": self.plant.sensor_noise_Xd,
            "dt_max": self.plant.dt_max,
            "tolerance": self.plant.tolerance,
            "seed": self.seed,
            "stepwise_inputs": self.stepwise_inputs,
            "summary": {k: s.to_dict() for k, s in self.summaries.items()},
            "moves": self.move_rows(),
        }

    def move_rows(self) -> list[dict[str, Any]]:
        """Per move and controller: final errors, saturation, cost and its ratio."""
        rows = []
        for i in range(self.starts.shape[0]):
            row: dict[str, Any] = {
                "traj_id": i,
                "start": self.starts[i].tolist(),
                "goal": self.goals[i].tolist(),
                "nominal_stage": self.nominal.stage[i],
                "nominal_status": self.nominal.status[i],
                "nominal_cost": float(self.nominal.cost[i]),
                "optimum_cost": float(self.optimum_cost[i]),
                "optimum_status": self.optimum_status[i],
            }
            for name, sc in self.scores.items():
                row[name] = {
                    "diverged": bool(sc.diverged[i]),
                    "final_position_error": float(sc.final_position_error[i]),
                    "final_speed": float(sc.final_speed[i]),
                    "worst_saturation": float(sc.worst_saturation[i]),
                    "saturated_periods": int(sc.saturated_periods[i]),
                    "cost": float(sc.cost[i]),
                    "cost_ratio": float(self.cost_ratio(name)[i]),
                    "travel_time": float(sc.travel_time[i]),
                }
            rows.append(row)
        return rows

    def samples_table(self) -> pa.Table:
        """The executed samples: one row per controller, move ``traj_id`` and period ``k``.

        ``x, y`` / ``xd, yd``: the state measured at the start of the period; ``ax, ay`` the
        commanded ``v_k``; ``h`` the period; ``tau1, tau2`` / ``tau1_end, tau2_end`` the forces
        the plant received at its start and end; ``saturation`` the worst commanded force over
        the period as a fraction of its limit; ``x_true, y_true, xd_true, yd_true`` the plant's
        true state at the start of the period.
        """
        import pyarrow as pa

        n = self.starts.shape[1]
        task, rate, acc, act = _names(n, self.executions)
        cols: dict[str, list[np.ndarray]] = {}
        for name, e in self.executions.items():
            B, N = e.h.shape
            part: dict[str, np.ndarray] = {
                "controller": np.full(B * N, name, dtype=object),
                "traj_id": np.repeat(np.arange(B, dtype=np.int32), N),
                "k": np.tile(np.arange(N, dtype=np.int16), B),
                "t": np.concatenate([np.zeros((B, 1)), np.cumsum(e.h, 1)[:, :-1]], 1).ravel(),
            }
            for names, values in ((task, e.X_meas), (rate, e.Xd_meas), (acc, e.v)):
                for j, col in enumerate(names):
                    part[col] = values[..., j].ravel()
            part["h"] = e.h.ravel()
            for j, a in enumerate(act):
                part[a] = e.tau_start[..., j].ravel()
                part[f"{a}_end"] = e.tau_end[..., j].ravel()
            part["saturation"] = e.saturation.ravel()
            for names, values in ((task, e.X[:, :-1]), (rate, e.Xd[:, :-1])):
                for j, col in enumerate(names):
                    part[f"{col}_true"] = values[..., j].ravel()
            for key, value in part.items():
                cols.setdefault(key, []).append(value)
        types = {"controller": pa.string(), "traj_id": pa.int32(), "k": pa.int16()}
        return pa.table(
            {
                key: pa.array(np.concatenate(parts), type=types.get(key, pa.float64()))
                for key, parts in cols.items()
            }
        )


def _plain(v: Any) -> Any:
    return list(v) if isinstance(v, tuple) else v


def _names(
    n: int, executions: Mapping[str, Execution]
) -> tuple[list[str], list[str], list[str], list[str]]:
    """Column names of the task coordinates, their rates, the controls and the actuators."""
    n_act = next(iter(executions.values())).tau_start.shape[-1] if executions else n
    task = ["x", "y"] if n == 2 else [f"x{j + 1}" for j in range(n)]
    return (
        task,
        [f"{t}d" for t in task],
        [f"a{t}" for t in task],
        [f"tau{j + 1}" for j in range(n_act)],
    )


def summarize(report: ExecutionReport, name: str) -> ControllerSummary:
    """The :class:`ControllerSummary` of controller ``name`` in ``report``."""
    sc, e = report.scores[name], report.executions[name]
    tol_p, tol_v = report.tolerances
    B = sc.cost.size
    within = (sc.final_position_error <= tol_p) & (sc.final_speed <= tol_v)
    periods = np.isfinite(e.saturation)
    per_sample = e.plan_seconds / max(B, 1)
    return ControllerSummary(
        controller=name,
        n_moves=B,
        n_diverged=int(sc.diverged.sum()),
        n_within=int(within.sum()),
        tol_position=tol_p,
        tol_speed=tol_v,
        final_position_error=_stats(sc.final_position_error),
        final_speed=_stats(sc.final_speed),
        worst_saturation=_stats(sc.worst_saturation),
        saturated_share=float((e.saturation[periods] > 1.0).mean()) if periods.any() else math.nan,
        cost_ratio=_stats(report.cost_ratio(name)),
        travel_time=_stats(sc.travel_time),
        plan_seconds_per_sample=_stats(per_sample[per_sample > 0])
        if name != "open_loop"
        else _stats(np.zeros(0)),
    )


def execute_moves(
    starts: Any,
    goals: Any,
    config: Config,
    plant: Machine | None = None,
    *,
    planner: MultiStagePlanner | None = None,
    nominal: Nominal | None = None,
    stepwise: OnlinePlanner | None = None,
    controllers: Sequence[str] = CONTROLLERS,
    optimum: bool | tuple[np.ndarray, tuple[str, ...]] = True,
    seed: int | None = None,
) -> ExecutionReport:
    """Execute moves from rest at ``starts`` to rest at ``goals`` (``(B, n)`` m) on a plant.

    Parameters
    ----------
    config : Config
        The planner's model (machine, limits, cost, ``problem.N``) and the ``execute`` section
        (gains, noise, integration).
    plant : Machine, optional
        The plant's true parameters (default: the model's, a perfect plant).
    planner : MultiStagePlanner, optional
        Makes the nominal plans (``replan``, ``open_loop``) unless ``nominal`` is given.
    nominal : Nominal, optional
    stepwise : OnlinePlanner, optional
        The paper's step-wise NeFuMOP (``stepwise``); its inputs (``state`` or
        ``state+goal``) from its input names.
    controllers : sequence of str
        Among :data:`CONTROLLERS`.
    optimum : bool or (costs, statuses)
        Compute the true-plant ALD optimum of every move (the cost ratios' reference), or
        take it as given (:func:`~pkmpipe.execution.baselines.optimum_costs` of this plant).
    seed : int, optional
        Noise seed (default ``execute.seed``); move ``b`` draws from child ``b``.
    """
    S, G = _moves(starts, goals, config)
    unknown = [c for c in controllers if c not in CONTROLLERS]
    if unknown or not controllers:
        raise ConfigError(
            f"controllers = {list(controllers)} is not allowed; choose among {', '.join(CONTROLLERS)}"
        )
    machine = config.machine if plant is None else plant
    p = Plant.of(config, machine)
    ex = config.execute
    seed = ex.seed if seed is None else int(seed)
    if nominal is None and any(c in ("replan", "open_loop") for c in controllers):
        if planner is None:
            raise ConfigError(
                "the replan and open_loop controllers need a planner or a nominal plan"
            )
        nominal = Nominal.of(planner, S, G)
    if "stepwise" in controllers and stepwise is None:
        raise ConfigError("the stepwise controller needs the step-wise NeFuMOP (stepwise=...)")
    N = config.problem.N if nominal is None else nominal.h.shape[1]
    n, n_act = S.shape[1], len(config.limits.tau_max)
    draws = noise_draws(seed, S.shape[0], N, n_act, n)
    inputs = _stepwise_inputs(stepwise, n) if stepwise is not None else None
    built: dict[str, Controller] = {}
    for name in controllers:
        if name == "stepwise" and stepwise is not None and inputs is not None:
            # queried off its training box on purpose (the outcome is what is measured)
            predict = functools.partial(stepwise.predict, extrapolate="ignore")
            built[name] = StepWise(config, predict, G, inputs, ex.kp, ex.kd)
        elif name == "replan" and nominal is not None:
            built[name] = ShrinkingHorizon(
                config, nominal.h, nominal.v, G, ex.kp, ex.kd, ex.min_free, ex.force_reserve
            )
        elif name == "open_loop" and nominal is not None:
            built[name] = OpenLoop(config, nominal.h, nominal.v, S)
    executions = {name: run_controller(c, p, S, G, N, draws, n_act) for name, c in built.items()}
    scores = {name: score(e, config) for name, e in executions.items()}
    if isinstance(optimum, tuple):
        opt_cost, opt_status = np.asarray(optimum[0], dtype=float), tuple(optimum[1])
    elif optimum:
        opt_cost, opt_status = optimum_costs(S, G, config, p)
    else:
        opt_cost, opt_status = np.full(S.shape[0], np.nan), ("",) * S.shape[0]
    if nominal is None:
        B = S.shape[0]
        nominal = Nominal(
            np.zeros((B, 0)), np.zeros((B, 0, n)), ("",) * B, ("",) * B, np.full(B, np.nan)
        )
    report = ExecutionReport(
        config, p, S, G, nominal, executions, scores, opt_cost, opt_status, seed, inputs
    )
    report.summaries.update({name: summarize(report, name) for name in executions})
    return report


def _stepwise_inputs(planner: OnlinePlanner, n: int) -> str:
    """``state`` for a planner of the ``2 n`` state inputs, else ``state+goal``."""
    return "state" if planner.n_inputs == 2 * n else "state+goal"


def _moves(starts: Any, goals: Any, config: Config) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals as ``(B, n)`` arrays; :class:`ConfigError` naming a move outside the
    workspace (the checks of :func:`~pkmpipe.ocp.problem.make_problem`)."""
    from pkmpipe.ocp.problem import make_problem

    try:
        S = np.atleast_2d(np.asarray(starts, dtype=np.float64))
        G = np.atleast_2d(np.asarray(goals, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise ConfigError(f"starts and goals must be numbers (m): {e}") from e
    if S.shape != G.shape or S.ndim != 2 or S.shape[0] == 0:
        raise ConfigError(f"starts {S.shape} and goals {G.shape} must have the same shape (B, n)")
    for i, (s, g) in enumerate(zip(S, G, strict=True)):
        try:
            make_problem(config, s, g)
        except ConfigError as e:
            raise ConfigError(f"move {i}: {e}") from e
    return S, G
