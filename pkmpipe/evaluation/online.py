"""The multi-stage online planner measured (SPEC §10): every proposal model, the planner, the
paper's step-wise planner and a crude k-NN floor, side by side on the same moves against the
ALD optima; latency against ALD; ALD warm-started from the learned plan against its cold start.

:func:`evaluate_online` computes an :class:`OnlineEvaluation` (typed, frozen); the report
renders it (:func:`pkmpipe.evaluation.markdown.render_online`, ``metrics.json`` via
:meth:`OnlineEvaluation.to_dict`) and
:func:`plot_online` draws its figure. ``pkm evaluate`` runs it on the data set's testing split,
``make bench`` (``bench/online.py``) on fresh pairs.

Per planner: share of moves feasible without ALD (every constraint within 1e-6 scaled, the goal
reached at rest within 1e-9); final position and speed error; cost ratio to the ALD optimum of
the same move (over the feasible moves: median, p95, max); worst scaled violation; seconds per
plan for one move per call and for the moves in one batch. Speeds are medians of repeats, and
are reported beside ALD's timed in the same run.
"""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import ConvergenceWarning
from pkmpipe.ocp.projection import project_to_goal
from pkmpipe.ocp.scoring import Scores, score
from pkmpipe.ocp.transcription import BatchData, Transcription
from pkmpipe.records import from_dict

__all__ = [
    "CRUDE_NEIGHBOURS",
    "OnlineEvaluation",
    "PlannerFigures",
    "WarmStartFigures",
    "crude_knn",
    "evaluate_online",
    "plot_online",
    "timed",
]

#: The crude floor: this many nearest training moves per query (the issue's baseline).
CRUDE_NEIGHBOURS = 20
#: Targets of the learned stage (issue 10), drawn on the figure.
TARGETS = {
    "cost_ratio_median": 1.003,
    "cost_ratio_p95": 1.01,
    "cost_ratio_max": 1.03,
    "feasible_share": 0.98,
}


def _q(a: np.ndarray) -> dict[str, float]:
    a = np.asarray(a, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"median": float("nan"), "p95": float("nan"), "max": float("nan")}
    return {
        "median": float(np.median(a)),
        "p95": float(np.percentile(a, 95)),
        "max": float(a.max()),
    }


@dataclass(frozen=True)
class PlannerFigures:
    """One planner on ``n`` moves (see the module docstring); seconds per plan."""

    name: str
    n: int
    feasible_share: float
    cost_ratio: dict[str, float]
    final_position_error: dict[str, float]
    final_speed: dict[str, float]
    worst_violation: dict[str, float]
    seconds_single: float
    seconds_batch: float
    note: str = ""
    cost_ratios: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)

    @classmethod
    def of(
        cls,
        name: str,
        feasible: np.ndarray,
        cost: np.ndarray,
        optimum: np.ndarray,
        final_err: np.ndarray,
        final_speed: np.ndarray,
        worst: np.ndarray,
        seconds_single: float,
        seconds_batch: float,
        note: str = "",
    ) -> PlannerFigures:
        ratio = np.where(feasible, np.asarray(cost) / np.asarray(optimum), np.nan)
        return cls(
            name,
            int(feasible.size),
            float(np.mean(feasible)),
            _q(ratio),
            _q(final_err),
            _q(final_speed),
            _q(worst),
            seconds_single,
            seconds_batch,
            note,
            ratio,
        )

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("cost_ratios")
        return d


@dataclass(frozen=True)
class WarmStartFigures:
    """ALD from the learned plans against its cold start, on the same ``n`` moves: medians of
    inner iterations and of CPU seconds per move (ALD's own accounting), the median wall
    seconds of ``n_single`` moves solved one at a time (the refinement of one move; per move
    the median of ``repeats``), the wall seconds of one batched solve of all (the median of
    ``repeats``, cold and warm solves interleaved), the relative cost gap
    ``(warm - cold) / cold`` (median, max of its absolute value) where both converged."""

    n: int
    converged_cold: int
    converged_warm: int
    inner_cold: float
    inner_warm: float
    outer_cold: float
    outer_warm: float
    cpu_cold: float
    cpu_warm: float
    single_cold: float
    single_warm: float
    n_single: int
    wall_cold: float
    wall_warm: float
    cost_gap_median: float
    cost_gap_abs_max: float
    share_same_optimum: float
    repeats: int = 1

    @property
    def inner_ratio(self) -> float:
        return self.inner_cold / max(self.inner_warm, 1e-300)

    @property
    def time_ratio(self) -> float:
        """Wall time of one move solved alone, cold over warm (medians)."""
        return self.single_cold / max(self.single_warm, 1e-300)

    @property
    def batch_time_ratio(self) -> float:
        return self.wall_cold / max(self.wall_warm, 1e-300)

    @property
    def cpu_ratio(self) -> float:
        return self.cpu_cold / max(self.cpu_warm, 1e-300)

    def to_dict(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "inner_ratio": self.inner_ratio,
            "time_ratio": self.time_ratio,
            "batch_time_ratio": self.batch_time_ratio,
            "cpu_ratio": self.cpu_ratio,
        }


@dataclass(frozen=True)
class OnlineEvaluation:
    """The online planner measured on ``n_moves`` moves (module docstring)."""

    source: str
    n_moves: int
    n_training_moves: int
    n_reference: int
    selected: tuple[str, ...]
    planners: tuple[PlannerFigures, ...]
    ald_seconds_single: float
    ald_seconds_batch: float
    warm: WarmStartFigures | None
    starts: np.ndarray = field(repr=False)
    goals: np.ndarray = field(repr=False)
    paths: dict[str, np.ndarray] = field(repr=False, default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "n_moves": self.n_moves,
            "n_training_moves": self.n_training_moves,
            "n_reference": self.n_reference,
            "selected": list(self.selected),
            "planners": [p.to_dict() for p in self.planners],
            "ald_seconds_single": self.ald_seconds_single,
            "ald_seconds_batch": self.ald_seconds_batch,
            "warm_start": None if self.warm is None else self.warm.to_dict(),
            "targets": dict(TARGETS),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> OnlineEvaluation:
        """The figures of :meth:`to_dict` (``metrics.json``); the moves and paths themselves
        (arrays) are not stored there and come back empty."""
        return from_dict(
            cls,
            {
                **d,
                "warm": d.get("warm_start"),
                "starts": np.zeros((0, 0)),
                "goals": np.zeros((0, 0)),
            },
        )


def timed(fn: Callable[[], object], repeats: int = 5) -> float:
    """Median wall seconds of ``repeats`` calls of ``fn`` (after one untimed call)."""
    fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return float(np.median(out))


def crude_knn(
    config: Config,
    train_starts: np.ndarray,
    train_goals: np.ndarray,
    train_h: np.ndarray,
    train_v: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    k: int = CRUDE_NEIGHBOURS,
) -> tuple[np.ndarray, np.ndarray, Scores]:
    """The issue's floor: per move, the ``k`` nearest training moves in ``(start, goal)``, each
    with its periods scaled by ``sqrt(L / L_i)`` (the length ratio), clipped and projected onto
    the goal, verified; the cheapest feasible kept (else the least violating). Returns
    ``h`` ``(B, N)``, ``v`` ``(B, N, n)`` and their scores."""
    from scipy.spatial import cKDTree

    k = min(k, len(train_starts))
    _, idx = cKDTree(np.hstack([train_starts, train_goals])).query(np.hstack([starts, goals]), k)
    idx = np.asarray(idx).reshape(len(starts), k)
    L = np.linalg.norm(goals - starts, axis=1)
    Li = np.linalg.norm(train_goals - train_starts, axis=1)
    h = train_h[idx] * np.sqrt(L[:, None] / Li[idx])[..., None]
    B, N = len(starts), train_h.shape[1]
    hlo, hhi = config.limits.h_min, config.limits.h_max
    h = np.clip(h.reshape(B * k, N), hlo, hhi)
    S, G = np.repeat(starts, k, 0), np.repeat(goals, k, 0)
    v = project_to_goal(h, train_v[idx].reshape(B * k, N, -1), S, np.zeros_like(S), G)
    tr = Transcription(config, (), False)
    sc = score(tr, h, v, BatchData.from_arrays(S, G))
    feas = sc.feasible.reshape(B, k)
    pick = np.where(
        feas.any(1),
        np.where(feas, sc.cost.reshape(B, k), np.inf).argmin(1),
        sc.worst_scaled_violation.reshape(B, k).argmin(1),
    )
    rows = np.arange(B) * k + pick
    keep = score(tr, h[rows], v[rows], BatchData.from_arrays(starts, goals))
    return h[rows], v[rows], keep


def evaluate_online(
    planner: Any,
    starts: np.ndarray,
    goals: np.ndarray,
    source: str,
    train: Any = None,
    stepwise: Mapping[str, tuple[Callable[[np.ndarray], np.ndarray], str]] | None = None,
    n_single: int = 20,
    repeats: int = 5,
    warm: bool = True,
    warm_repeats: int = 1,
) -> OnlineEvaluation:
    """Measure ``planner`` (a :class:`~pkmpipe.online.planner.MultiStagePlanner`) on the moves
    ``starts``, ``goals`` ``(B, n)``.

    The moves are first solved by ALD from its cold start, in one batch (the reference of the
    cost ratios and of the warm start; moves where ALD does not converge are left out), and
    three of them one by one (the single-solve time). ``train``: the training moves
    (:class:`~pkmpipe.online.training.MoveData`) for the crude k-NN floor. ``stepwise``: the
    paper's step-wise planners, ``{label: (predict, inputs)}``, run in closed loop.
    Single-call latency: the median over ``n_single`` moves of one call each (each the median
    of ``repeats``); batch: the median of ``repeats`` calls on all moves, per move. Warm start
    against cold start: times are medians of ``warm_repeats`` (:class:`WarmStartFigures`).
    """
    from pkmpipe.ald import solve, solve_batch
    from pkmpipe.ocp.problem import make_problem

    cfg = planner.config
    problems = [make_problem(cfg, s, g) for s, g in zip(starts, goals, strict=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        t0 = time.perf_counter()
        cold = solve_batch(problems)
        wall_cold = time.perf_counter() - t0
        ald_batch = wall_cold / len(problems)
        ald_single = float(
            np.median([timed(functools.partial(solve, p), repeats=1) for p in problems[:3]])
        )
    # moves where ALD did not converge keep their figures but get no cost ratio
    opt_ok = np.array([r.success for r in cold])
    ref = np.where(opt_ok, np.array([r.cost for r in cold]), np.nan)
    sel = np.arange(len(problems))
    S, G = starts, goals
    figures: list[PlannerFigures] = []
    paths: dict[str, np.ndarray] = {"ALD": np.array([cold[i].trajectory.X for i in sel])}
    singles = np.arange(min(n_single, len(sel)))

    def learned_figures(name: str, models: tuple[str, ...] | None) -> Any:
        lb = planner.learned(S, G, models)
        batch = timed(functools.partial(planner.learned, S, G, models), repeats) / len(sel)
        single = float(
            np.median(
                [
                    timed(functools.partial(planner.learned, S[i], G[i], models), repeats)
                    for i in singles
                ]
            )
        )
        sc = lb.scores
        figures.append(
            PlannerFigures.of(
                name,
                sc.feasible,
                sc.cost,
                ref,
                sc.final_position_error,
                sc.final_speed,
                sc.worst_scaled_violation,
                single,
                batch,
                note="ensemble of every model" if models is not None and len(models) > 1 else "",
            )
        )
        paths[name] = lb.evaluation.X
        return lb

    chosen = learned_figures(f"planner ({'+'.join(planner.default_models)})", None)
    for name in planner.models:
        learned_figures(name, (name,))
    if len(planner.models) > 1:
        learned_figures("ensemble", tuple(planner.models))
    if train is not None:
        tr = train

        def crude() -> Any:
            return crude_knn(cfg, tr.starts, tr.goals, tr.h, tr.v, S, G)

        def crude_one(i: int) -> Any:
            return crude_knn(cfg, tr.starts, tr.goals, tr.h, tr.v, S[i : i + 1], G[i : i + 1])

        _, _, sc = crude()
        batch = timed(crude, repeats) / len(sel)
        single = float(
            np.median([timed(functools.partial(crude_one, int(i)), repeats) for i in singles])
        )
        figures.append(
            PlannerFigures.of(
                f"crude k-NN ({CRUDE_NEIGHBOURS} nearest, floor)",
                sc.feasible,
                sc.cost,
                ref,
                sc.final_position_error,
                sc.final_speed,
                sc.worst_scaled_violation,
                single,
                batch,
            )
        )
    for label, (fn, inputs) in (stepwise or {}).items():
        figures.append(_stepwise(label, fn, inputs, cfg, S, G, ref, singles, repeats))
    warm_figs = (
        _warm_start(planner, chosen, problems, cold, wall_cold, len(singles), warm_repeats)
        if warm
        else None
    )
    return OnlineEvaluation(
        source=source,
        n_moves=len(sel),
        n_training_moves=int(planner.metadata.get("n_training_moves", 0)),
        n_reference=int(opt_ok.sum()),
        selected=tuple(planner.default_models),
        planners=tuple(figures),
        ald_seconds_single=ald_single,
        ald_seconds_batch=ald_batch,
        warm=warm_figs,
        starts=S,
        goals=G,
        paths=paths,
    )


def _stepwise(
    label: str,
    fn: Callable[[np.ndarray], np.ndarray],
    inputs: str,
    cfg: Config,
    S: np.ndarray,
    G: np.ndarray,
    ref: np.ndarray,
    singles: np.ndarray,
    repeats: int,
) -> PlannerFigures:
    """The paper's step-wise planner in closed loop (:mod:`pkmpipe.evaluation.rollout`)."""
    from pkmpipe.evaluation.rollout import closed_loop_batch, plan_online

    ro = closed_loop_batch(fn, S, G, cfg, inputs=inputs)
    err = np.array([r.final_position_error for r in ro])
    speed = np.array([r.final_speed for r in ro])
    worst = np.array([r.max_violation for r in ro])
    feasible = (
        (np.nan_to_num(worst, nan=np.inf) <= 1e-6)
        & (np.nan_to_num(err, nan=np.inf) <= 1e-9)
        & (speed <= 1e-9)
    )

    def run(i: int | None) -> Any:
        rows = slice(None) if i is None else slice(i, i + 1)
        return plan_online(fn, S[rows], G[rows], cfg, inputs=inputs)

    batch = timed(functools.partial(run, None), repeats) / len(S)
    single = float(np.median([timed(functools.partial(run, int(i)), repeats) for i in singles[:5]]))
    cost = np.array([r.cost for r in ro])
    diverged = int(sum(r.diverged for r in ro))
    fig = PlannerFigures.of(
        label,
        feasible,
        cost,
        ref,
        err,
        speed,
        worst,
        single,
        batch,
        note=f"closed loop; {diverged} diverged",
    )
    # its cost ratios over every move that did not diverge (it never reaches the goal exactly)
    return PlannerFigures(
        fig.name,
        fig.n,
        fig.feasible_share,
        _q(cost / ref),
        fig.final_position_error,
        fig.final_speed,
        fig.worst_violation,
        single,
        batch,
        fig.note,
        cost / ref,
    )


def _warm_start(
    planner: Any,
    lb: Any,
    problems: list,
    cold: list,
    wall_cold: float,
    n_single: int,
    repeats: int = 1,
) -> WarmStartFigures:
    """ALD from the planner's learned plans against the cold start (same moves); the cost gap
    over the moves where both converged. ``cold``, ``wall_cold``: the cold batched solve
    already made (one of the ``repeats``)."""
    from pkmpipe.ald import solve, solve_batch

    starts = [(lb.h[i], lb.v[i]) for i in range(lb.n)]

    def wall(fn: Callable[[], Any]) -> tuple[float, Any]:
        t0 = time.perf_counter()
        out = fn()
        return time.perf_counter() - t0, out

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        walls_cold, walls_warm = [wall_cold], []
        for r in range(repeats):
            if r:
                walls_cold.append(wall(functools.partial(solve_batch, problems))[0])
            t, warm = wall(functools.partial(solve_batch, problems, warm_start=starts))
            walls_warm.append(t)
        single_cold, single_warm = [], []
        for i in range(n_single):
            c_i, w_i = [], []
            for _ in range(repeats):
                c_i.append(wall(functools.partial(solve, problems[i]))[0])
                w_i.append(wall(functools.partial(solve, problems[i], warm_start=starts[i]))[0])
            single_cold.append(float(np.median(c_i)))
            single_warm.append(float(np.median(w_i)))
        wall_cold, wall_warm = float(np.median(walls_cold)), float(np.median(walls_warm))
    both = np.array([c.success and w.success for c, w in zip(cold, warm, strict=True)])
    cc = np.array([r.cost for r in cold])
    wc = np.array([r.cost for r in warm])
    gap = np.where(both, (wc - cc) / cc, np.nan)
    return WarmStartFigures(
        n=len(problems),
        converged_cold=int(sum(r.success for r in cold)),
        converged_warm=int(sum(r.success for r in warm)),
        inner_cold=float(np.median([r.n_inner for r in cold])),
        inner_warm=float(np.median([r.n_inner for r in warm])),
        outer_cold=float(np.median([r.n_outer for r in cold])),
        outer_warm=float(np.median([r.n_outer for r in warm])),
        cpu_cold=float(np.median([r.cpu_seconds for r in cold])),
        cpu_warm=float(np.median([r.cpu_seconds for r in warm])),
        single_cold=float(np.median(single_cold)) if single_cold else np.nan,
        single_warm=float(np.median(single_warm)) if single_warm else np.nan,
        n_single=n_single,
        wall_cold=wall_cold,
        wall_warm=wall_warm,
        cost_gap_median=_q(gap)["median"],
        cost_gap_abs_max=_q(np.abs(gap))["max"],
        share_same_optimum=float(np.mean(np.abs(gap[both]) <= 1e-6)) if both.any() else np.nan,
        repeats=repeats,
    )


def plot_online(ev: OnlineEvaluation, config: Config, n_paths: int = 6) -> Any:
    """Left: paths of the first moves (ALD solid, the planner dashed); right: cost ratio to the
    ALD optimum per move and planner (feasible moves; the targets dotted)."""
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle

    fig = Figure(figsize=(12, 5), layout="constrained")
    axs = fig.subplots(1, 2)
    ws = config.workspace
    axs[0].add_patch(
        Rectangle(
            (ws.x_min, ws.y_min), ws.x_max - ws.x_min, ws.y_max - ws.y_min, fill=False, ls=":"
        )
    )
    planner_name = ev.planners[0].name
    for i in range(min(n_paths, ev.n_moves)):
        c = f"C{i % 10}"
        A = ev.paths["ALD"][i]
        axs[0].plot(A[:, 0], A[:, 1], "-", color=c, label="ALD" if i == 0 else None)
        P = ev.paths[planner_name][i]
        axs[0].plot(P[:, 0], P[:, 1], "--", color=c, label=planner_name if i == 0 else None)
        axs[0].plot(*A[0], "o", color=c, ms=4)
        axs[0].plot(*A[-1], "s", color=c, ms=5)
    axs[0].set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title="paths: ALD vs learned")
    for j, p in enumerate(ev.planners):
        r = p.cost_ratios
        ok = np.isfinite(r)
        jitter = j + 0.25 * (np.linspace(-1, 1, r.size) if r.size > 1 else np.zeros(1))
        axs[1].plot(jitter[ok], r[ok] - 1.0, ".", color=f"C{j % 10}", ms=3)
    for key, ls in (("cost_ratio_median", ":"), ("cost_ratio_p95", "--"), ("cost_ratio_max", "-.")):
        axs[1].axhline(TARGETS[key] - 1.0, color="k", lw=0.8, ls=ls, label=f"target {key[11:]}")
    axs[1].set_yscale("log")
    axs[1].set_xticks(
        range(len(ev.planners)), [p.name for p in ev.planners], rotation=30, ha="right", fontsize=7
    )
    axs[1].set(ylabel="cost ratio - 1 (to the ALD optimum)", title="cost ratio per move")
    for ax in axs:
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    return fig
