"""The evaluation report's sections as typed, frozen results (SPEC §8–10).

Each section of :func:`~pkmpipe.evaluation.report.run_evaluate` returns one of these records;
:class:`EvaluationReport` holds them all. ``metrics.json`` is :meth:`EvaluationReport.to_dict`
(NaN as ``null``), and :meth:`EvaluationReport.from_dict` reads it back, so ``report.md``
(:mod:`pkmpipe.evaluation.markdown`) and the ``pkm evaluate`` tables are rendered from these
records alone, whether the report was just built or read from disk.

Units: seconds (s) for times and periods, the machine's units for positions and forces (its
``task_units``, ``actuator_units``); costs and energies are SPEC §4's normalized terms (s).
A case or section the configuration does not admit is a :class:`~pkmpipe.records.Skipped`
with its reason.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.evaluation.metrics import electric_energy_left
from pkmpipe.evaluation.online import OnlineEvaluation
from pkmpipe.execution.robustness import RobustnessResult
from pkmpipe.records import Skipped, decode, from_dict, to_dict
from pkmpipe.result import OuterRecord, PlanResult

__all__ = [
    "Anchor",
    "CaseGeometry",
    "CircleCase",
    "CirclePrediction",
    "ClosedLoop",
    "ClosedLoopPair",
    "ClosedLoopSummary",
    "Conditioning",
    "ConditioningReference",
    "DatasetSummary",
    "EvaluationReport",
    "MachineSummary",
    "MassSensitivity",
    "ModelSummary",
    "OptimaSummary",
    "Outcome",
    "PairOptimum",
    "PairRollout",
    "PaperCase",
    "PassagesCase",
    "Perturbation",
    "QuerySpeed",
    "RmsSplit",
    "Skipped",
    "Solve",
    "Speed",
    "Stats",
    "Table2Row",
    "TimeEnergy",
    "TrainingHistory",
]


@dataclass(frozen=True)
class Stats:
    """``n`` finite values, their median, mean, min and max (NaN for none)."""

    n: int
    median: float
    mean: float
    min: float
    max: float

    @classmethod
    def of(cls, values: Sequence[float] | np.ndarray) -> Stats:
        a = np.asarray(values, dtype=np.float64).ravel()
        a = a[np.isfinite(a)]
        if a.size == 0:
            return cls(0, math.nan, math.nan, math.nan, math.nan)
        return cls(
            int(a.size), float(np.median(a)), float(np.mean(a)), float(np.min(a)), float(np.max(a))
        )


# --- ALD solves --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Solve:
    """The figures of one ALD solve.

    ``eq_precision`` is the worst residual of the equalities of the returned solution (the
    final state and, with ``limits.tol_pass = 0``, the passages); ``ineq_precision`` the worst
    scaled violation of every other constraint (0 where all hold); ``inner_per_outer`` the
    mean inner iterations per outer one; ``wall_seconds`` the solve's wall-clock as timed by
    the caller; ``active``: constraint kinds with active rows at the optimum, and how many;
    ``history``: one row per outer iteration (the paper's Table II).
    """

    status: str
    travel_time: float
    cost: float
    energy: float
    cost_kinetic: float
    cost_time: float
    n_outer: int
    n_inner: int
    inner_per_outer: float
    cpu_seconds: float
    wall_seconds: float
    eq_precision: float
    ineq_precision: float
    max_violation: float
    kkt_residual: float
    violations: dict[str, float]
    active: dict[str, int]
    periods: tuple[float, ...]
    history: tuple[OuterRecord, ...]

    @classmethod
    def of(
        cls, result: PlanResult, wall_seconds: float = math.nan, exact_passages: bool = False
    ) -> Solve:
        viol = result.violations
        eq_kinds = {"final_state", "passage"} if exact_passages else {"final_state"}
        return cls(
            status=result.status.value,
            travel_time=result.travel_time,
            cost=result.cost,
            energy=result.cost_energy,
            cost_kinetic=result.cost_kinetic,
            cost_time=result.cost_time,
            n_outer=result.n_outer,
            n_inner=result.n_inner,
            inner_per_outer=result.n_inner / result.n_outer if result.n_outer else math.nan,
            cpu_seconds=result.cpu_seconds,
            wall_seconds=wall_seconds,
            eq_precision=max([v for k, v in viol.items() if k in eq_kinds] or [0.0]),
            ineq_precision=max([v for k, v in viol.items() if k not in eq_kinds] or [0.0]),
            max_violation=result.max_violation,
            kkt_residual=result.kkt_residual,
            violations=dict(viol),
            active={k: n for k, n in result.active.items() if n},
            periods=tuple(result.trajectory.h.tolist()),
            history=tuple(result.history),
        )


#: An ALD case of the report: solved, or not admitted by the configuration (why).
Outcome = Solve | Skipped


def _outcome(data: Mapping[str, Any]) -> Outcome:
    return decode(Outcome, data)


@dataclass(frozen=True)
class Table2Row:
    """Paper Table II: the reference move planned with ``N`` samples."""

    N: int
    outcome: Outcome

    def to_dict(self) -> dict[str, Any]:
        return {"N": self.N, **to_dict(self.outcome)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Table2Row:
        return cls(int(d["N"]), _outcome(d))


@dataclass(frozen=True)
class PaperCase:
    """Paper Figs. 6–7: the reference move (``start`` → ``goal``, at rest) at the configured N."""

    start: tuple[float, ...]
    goal: tuple[float, ...]
    outcome: Outcome

    def to_dict(self) -> dict[str, Any]:
        return {"start": list(self.start), "goal": list(self.goal), **to_dict(self.outcome)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PaperCase:
        return cls(
            decode(tuple[float, ...], d["start"]), decode(tuple[float, ...], d["goal"]), _outcome(d)
        )


@dataclass(frozen=True)
class TimeEnergy:
    """Paper Fig. 8: the time–energy optimum against the energy-only one (``w_t = 0``, periods
    frozen at ``T_max / N``); the percentages where both were solved."""

    time_energy: Outcome
    energy_only: Outcome
    paper_percent: float
    ipopt_percent: float
    percent_faster: float | None = None
    energy_change_percent: float | None = None


@dataclass(frozen=True)
class PassagesCase:
    """Paper Fig. 9: the reference move through imposed ``passages`` (task units), within
    ``tol_pass``; the samples they are imposed at and the errors reached, where solved."""

    passages: tuple[tuple[float, ...], ...]
    tol_pass: float
    paper_precision: float
    outcome: Outcome
    passage_indices: tuple[int, ...] | None = None
    passage_errors: tuple[float, ...] | None = None
    max_passage_error: float | None = None

    def to_dict(self) -> dict[str, Any]:
        d = to_dict(self)
        outcome = d.pop("outcome")
        head = {k: d.pop(k) for k in ("passages", "tol_pass", "paper_precision")}
        return {**head, **outcome, **d}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PassagesCase:
        return from_dict(cls, {**d, "outcome": d})


@dataclass(frozen=True)
class MassSensitivity:
    """Paper Fig. 10: the reference move with the EE masses ``m_ee`` (kg): the configured one
    (``base``) and the one set beside it (``heavy``); the changes in % where both were solved."""

    m_ee: tuple[float, float]
    base: Outcome
    heavy: Outcome
    travel_time_change_percent: float | None = None
    energy_change_percent: float | None = None


@dataclass(frozen=True)
class CirclePrediction:
    """A learned planner's forces and periods along the ALD circle's states (paper Fig. 13).

    RMS and largest errors against ALD's ``tau_k^-`` (per actuator, actuator units) and
    ``h_k`` (s); travel times (s); energies by the left-point rule on both sides (s) and their
    difference in % of ALD's; the predicted series ``tau`` (per actuator) and ``h``.
    """

    rms_tau: dict[str, float]
    rms_h: float
    max_abs_tau: float
    max_abs_h: float
    travel_time_ald: float
    travel_time_nefumop: float
    energy_ald: float
    energy_nefumop: float
    energy_difference_percent: float
    tau: dict[str, tuple[float, ...]]
    h: tuple[float, ...]

    @classmethod
    def of(cls, result: PlanResult, predicted: np.ndarray, config: Config) -> CirclePrediction:
        """``predicted`` (N, n_act + 1): the planner's forces and ``h`` (s) at the ALD states
        ``X_k, Ẋ_k``, ``k = 0 … N-1``, against ALD's ``tau_k^-`` and ``h_k``."""
        tr = result.trajectory
        tau_max = config.limits.tau_max
        actuators = config.machine.actuator_names
        err_tau = predicted[:, :-1] - tr.tau_start
        err_h = predicted[:, -1] - tr.h
        e_ald = electric_energy_left(tr.tau_start, tr.h, tau_max)
        e_nf = electric_energy_left(predicted[:, :-1], predicted[:, -1], tau_max)
        return cls(
            rms_tau={
                a: float(np.sqrt(np.mean(err_tau[:, i] ** 2))) for i, a in enumerate(actuators)
            },
            rms_h=float(np.sqrt(np.mean(err_h**2))),
            max_abs_tau=float(np.abs(err_tau).max()),
            max_abs_h=float(np.abs(err_h).max()),
            travel_time_ald=float(tr.h.sum()),
            travel_time_nefumop=float(predicted[:, -1].sum()),
            energy_ald=e_ald,
            energy_nefumop=e_nf,
            energy_difference_percent=100.0 * (e_nf - e_ald) / e_ald if e_ald > 0 else math.nan,
            tau={a: tuple(predicted[:, i].tolist()) for i, a in enumerate(actuators)},
            h=tuple(predicted[:, -1].tolist()),
        )

    def to_dict(self) -> dict[str, Any]:
        d = to_dict(self)
        rms, tau = d.pop("rms_tau"), d.pop("tau")
        h = d.pop("h")
        return {**{f"rms_{a}": v for a, v in rms.items()}, **d, **tau, "h": h}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CirclePrediction:
        actuators = [k[4:] for k in d if k.startswith("rms_") and k != "rms_h"]
        return from_dict(
            cls,
            {
                **d,
                "rms_tau": {a: d[f"rms_{a}"] for a in actuators},
                "tau": {a: d[a] for a in actuators},
            },
        )


@dataclass(frozen=True)
class CircleCase:
    """Paper Fig. 13: the circle planned by ALD (its worst passage error, task units), and each
    planner variant's predictions along it."""

    ald: Outcome
    max_passage_error: float | None = None
    predictions: dict[str, CirclePrediction] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        ald = to_dict(self.ald)
        if self.max_passage_error is not None:
            ald["max_passage_error"] = self.max_passage_error
        return {"ald": ald, **{k: p.to_dict() for k, p in self.predictions.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CircleCase:
        ald = d["ald"]
        return cls(
            _outcome(ald),
            decode(float | None, ald["max_passage_error"]) if "max_passage_error" in ald else None,
            {k: CirclePrediction.from_dict(v) for k, v in d.items() if k != "ald"},
        )


# --- the machine, the data set, conditioning -----------------------------------------------------


@dataclass(frozen=True)
class CircleGeometry:
    """A circle in the first two task coordinates: centre (task units) and radius."""

    centre: tuple[float, ...]
    radius: float


@dataclass(frozen=True)
class CaseGeometry:
    """The report's reference move, its passages and circle (task units), and where they come
    from (the paper's, or derived from the machine's box)."""

    start: tuple[float, ...]
    goal: tuple[float, ...]
    passages: tuple[tuple[float, ...], ...]
    circle: CircleGeometry | None
    source: str


@dataclass(frozen=True)
class MachineSummary:
    """What the report is laid out by: the machine's kind, names and units, the learned
    outputs, the unit of every column name, the reference cases."""

    kind: str
    task_names: tuple[str, ...]
    task_units: tuple[str, ...]
    actuator_names: tuple[str, ...]
    actuator_units: tuple[str, ...]
    outputs: tuple[str, ...]
    units: dict[str, str]
    cases: CaseGeometry

    @property
    def is_paper(self) -> bool:
        """The paper's machine (whose reference move is the paper case)."""
        return self.kind == "biglide"


@dataclass(frozen=True)
class DatasetSummary:
    """The data set: trajectories, per status and split, median solve seconds per trajectory."""

    n_trajectories: int
    status: dict[str, int]
    splits: dict[str, int]
    solve_seconds_median: float


@dataclass(frozen=True)
class ConditioningReference:
    """The reference move against the conditioning limit: its straight line's largest kappa
    (infinite beyond the type-2 singularity), its initial guess's and ALD optimum's."""

    status: str
    straight_line_max_kappa: float
    initial_max_kappa: float
    optimum_max_kappa: float
    optimum_conditioning_violation: float
    active: int


@dataclass(frozen=True)
class Conditioning:
    """How the conditioning limit shapes the moves: the share of the data set's converged moves
    on which it is active (``rule``); for planar machines the share of the box it excludes and
    of the moves whose straight line it cuts; the reference move's straight line against ALD."""

    kappa_max: float
    n_converged: int
    n_active: int
    active_share: float
    kappa_max_seen: float
    rule: str
    box_share_excluded: float | None = None
    straight_line_cut_share: float | None = None
    straight_line_cut_converged: int | None = None
    straight_line_cut_n: int | None = None
    reference: ConditioningReference | None = None


# --- learned planners ------------------------------------------------------------------------------


@dataclass(frozen=True)
class TrainingHistory:
    """RMS per epoch (normalized) on the training and the checking split."""

    train_rms: tuple[float, ...]
    check_rms: tuple[float, ...]


@dataclass(frozen=True)
class ModelSummary:
    """One trained planner variant: where it comes from, its inputs and premise features, its
    rules, epochs (run, kept), training seconds and rows."""

    source: str
    inputs: tuple[str, ...]
    features: tuple[str, ...]
    consequent: str
    n_rules: int
    n_epochs: int
    best_epoch: int
    training_seconds: float
    training_rows: int
    history: TrainingHistory


@dataclass(frozen=True)
class RmsSplit:
    """RMS error of a planner on ``n`` rows: ``normalized`` by the training split's output
    ranges (per output, and ``all``: the paper's RMS), ``physical`` per output in its units."""

    n: int
    normalized: dict[str, float]
    physical: dict[str, float]

    @classmethod
    def of(
        cls,
        predict: Any,
        X: np.ndarray,
        Y: np.ndarray,
        output_bounds: np.ndarray,
        output_names: Sequence[str],
    ) -> RmsSplit:
        """``predict`` on ``X`` (n, d) against ``Y`` (n, m); ``output_bounds`` (2, m)."""
        n = int(np.shape(X)[0])
        if n == 0:
            return cls(
                0,
                {o: math.nan for o in (*output_names, "all")},
                {o: math.nan for o in output_names},
            )
        span = output_bounds[1] - output_bounds[0]
        err = predict(X) - Y
        per = np.sqrt(np.mean((err / span) ** 2, 0))
        return cls(
            n,
            {
                **{o: float(v) for o, v in zip(output_names, per, strict=True)},
                "all": float(np.sqrt(np.mean((err / span) ** 2))),
            },
            {o: float(v) for o, v in zip(output_names, np.sqrt(np.mean(err**2, 0)), strict=True)},
        )


@dataclass(frozen=True)
class Perturbation:
    """The perturbed inputs of Table IV: ``fraction`` of the training range, ``seed``, rule."""

    fraction: float
    seed: int
    rule: str


# --- closed loop --------------------------------------------------------------------------------


@dataclass(frozen=True)
class PairOptimum:
    """The ALD optimum of a testing pair, from the data set."""

    cost: float
    travel_time: float
    max_violation: float


@dataclass(frozen=True)
class PairRollout:
    """A step-wise planner in closed loop on one pair (:mod:`pkmpipe.evaluation.rollout`):
    final position error (task units) and speed, travel time (s), cost and its terms, worst
    scaled violation (per kind), periods clipped, cost over the ALD optimum's."""

    diverged: bool
    final_position_error: float
    final_speed: float
    travel_time: float
    cost: float
    cost_energy: float
    cost_kinetic: float
    cost_time: float
    max_violation: float
    violations: dict[str, float]
    h_clipped: int
    cost_ratio: float


@dataclass(frozen=True)
class ClosedLoopPair:
    """One testing pair: its ALD optimum and each variant's closed loop."""

    traj_id: int
    start: tuple[float, ...]
    goal: tuple[float, ...]
    ald: PairOptimum
    rollouts: dict[str, PairRollout]

    def to_dict(self) -> dict[str, Any]:
        d = to_dict(self)
        rollouts = d.pop("rollouts")
        return {**d, **rollouts}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ClosedLoopPair:
        head = {"traj_id", "start", "goal", "ald"}
        return from_dict(cls, {**d, "rollouts": {k: v for k, v in d.items() if k not in head}})


@dataclass(frozen=True)
class ClosedLoopSummary:
    """A variant in closed loop over every testing pair."""

    n_diverged: int
    n_within_tol_pass: int
    n_within_1cm: int
    final_position_error: Stats
    final_speed: Stats
    travel_time: Stats
    cost: Stats
    cost_ratio: Stats
    max_violation: Stats
    h_clipped: int


@dataclass(frozen=True)
class OptimaSummary:
    """The ALD optima of the testing pairs."""

    cost: Stats
    travel_time: Stats
    max_violation: Stats


@dataclass(frozen=True)
class ClosedLoop:
    """The paper's step-wise planners in closed loop on the testing pairs (``rule``) against
    the ALD optima; pairs whose ALD solve did not converge are left out."""

    n_pairs: int
    n_excluded_not_converged: int
    N: int
    rule: str
    optima: OptimaSummary
    variants: dict[str, ClosedLoopSummary]
    pairs: tuple[ClosedLoopPair, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_pairs": self.n_pairs,
            "n_excluded_not_converged": self.n_excluded_not_converged,
            "N": self.N,
            "rule": self.rule,
            "summary": {
                "ald": to_dict(self.optima),
                **{k: to_dict(v) for k, v in self.variants.items()},
            },
            "pairs": [p.to_dict() for p in self.pairs],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ClosedLoop:
        s = d["summary"]
        return from_dict(
            cls, {**d, "optima": s["ald"], "variants": {k: v for k, v in s.items() if k != "ald"}}
        )


# --- speed, anchors ------------------------------------------------------------------------------


@dataclass(frozen=True)
class QuerySpeed:
    """A variant's speed: one query and one online trajectory (s), their speedups over one ALD
    solve of the reference move (wall), its training seconds and their ratio to the paper's."""

    query_seconds: float
    online_trajectory_seconds: float
    speedup_query_vs_ald: float
    speedup_trajectory_vs_ald: float
    training_seconds: float
    training_vs_paper: float


@dataclass(frozen=True)
class Speed:
    """One ALD solve of the reference move (wall, CPU s), the data set's median solve seconds,
    the paper's training seconds, and each variant's :class:`QuerySpeed`."""

    ald_solve_wall_seconds: float
    ald_solve_cpu_seconds: float
    dataset_solve_seconds_median: float
    paper_training_seconds: float
    variants: dict[str, QuerySpeed]

    def to_dict(self) -> dict[str, Any]:
        d = to_dict(self)
        variants = d.pop("variants")
        return {**d, **variants}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Speed:
        head = {f for f in cls.__dataclass_fields__ if f != "variants"}
        return from_dict(cls, {**d, "variants": {k: v for k, v in d.items() if k not in head}})


@dataclass(frozen=True)
class Anchor:
    """One of the paper's figures (SPEC §8, as the paper states it) beside ours (a number, or
    several)."""

    what: str
    paper: str
    ours: Any


# --- the report -------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class EvaluationReport:
    """Every section of the evaluation report (``metrics.json``, module docstring).

    ``anchors_paper``: the paper's figures by name; ``figures``: file name -> caption of every
    figure written; ``seconds``: wall-clock of the build.
    """

    stage: str
    config_hash: str
    N: int
    anchors_paper: dict[str, Any]
    machine: MachineSummary
    dataset: DatasetSummary
    convergence_warnings: int
    table2: tuple[Table2Row, ...]
    paper_case: PaperCase
    time_energy: TimeEnergy
    passages: PassagesCase
    mass_sensitivity: MassSensitivity
    circle: CircleCase
    conditioning: Conditioning | None = None
    models: dict[str, ModelSummary]
    rms: dict[str, dict[str, RmsSplit]]
    perturbation: Perturbation
    closed_loop: ClosedLoop
    speed: Speed
    online: OnlineEvaluation | Skipped | None = None
    robustness: RobustnessResult | Skipped | None = None
    anchors: tuple[Anchor, ...]
    figures: dict[str, str]
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EvaluationReport:
        return from_dict(cls, d)
