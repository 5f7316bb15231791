"""The multi-stage online planner (SPEC §10): propose, project, verify, refine.

For ``B`` moves from rest at ``X_0`` to rest at ``X_T``:

1. **Propose.** Every proposal model (:mod:`pkmpipe.online.proposal`) gives each move's whole
   trajectory in one evaluation: ``K`` candidates per move.
2. **Project.** Each candidate is decoded (periods and velocity profile), repaired without
   optimizing (speeds clamped, distance fitted by time scaling within the period bounds:
   :mod:`pkmpipe.online.repair`), and moved onto ``X_N = X_T``, ``Ẋ_N = 0`` by the exact
   minimum-norm correction of ``v`` (:func:`pkmpipe.ocp.projection.project_to_goal`).
3. **Verify.** Every candidate is scored by the code that scores an ALD solution
   (:func:`pkmpipe.ocp.transcription.evaluate`, :func:`pkmpipe.ocp.scoring.score`, on numpy).
   Candidates whose forces exceed a limit get their offending periods stretched
   (:func:`~pkmpipe.online.repair.stretch_periods`) and are projected and verified again, up to
   ``online.repair_rounds`` times. The cheapest feasible candidate of each move is kept
   (stage ``learned``, status ``feasible``); a move with none keeps its least violating one.
4. **Refine** (where verification failed, or for every move with ``refine="always"``): ALD
   warm-started from the kept candidate (:func:`pkmpipe.ald.solve_batch`); stage ``refined``
   and ALD's status. A plan that is neither verified nor refined to convergence says so in its
   status (``infeasible``, ``max_iter``), never silently.

Stages 1–3 are vectorized numpy over the ``K B`` candidates: one call plans a batch.
"""

from __future__ import annotations

import enum
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from pkmpipe.artifacts import config_differences
from pkmpipe.config import Config
from pkmpipe.exceptions import ArtifactError, ConfigError, ConvergenceWarning, DataError
from pkmpipe.ocp.projection import project_to_goal
from pkmpipe.ocp.scoring import Scores, score
from pkmpipe.ocp.transcription import BatchData, Evaluation, Transcription, evaluate, forces
from pkmpipe.online import repair
from pkmpipe.online.encoding import decode, move_frame
from pkmpipe.online.proposal import (
    Proposal,
    load_basis,
    load_proposal,
    move_inputs,
    read_json,
)
from pkmpipe.result import PlanResult, Trajectory

__all__ = [
    "PROPOSAL_DIR",
    "LearnedBatch",
    "MovePlan",
    "MultiStagePlanner",
    "PlanStatus",
    "ald_move",
    "model_directory",
]

#: Folder of ``DIR/model`` that holds the proposal models.
PROPOSAL_DIR = "proposal"

Refine = bool | Literal["always"]


class PlanStatus(enum.Enum):
    """What a returned plan is."""

    FEASIBLE = "feasible"
    CONVERGED = "converged"
    MAX_ITER = "max_iter"
    INFEASIBLE = "infeasible"

    @property
    def message(self) -> str:
        return _MESSAGES[self]


_MESSAGES = {
    PlanStatus.FEASIBLE: "learned plan verified: every constraint holds, goal reached at rest",
    PlanStatus.CONVERGED: "refined by ALD to its optimality and feasibility tolerances",
    PlanStatus.MAX_ITER: "refined by ALD, iteration limit reached before its tolerances",
    PlanStatus.INFEASIBLE: "no feasible plan: the learned plan fails verification and was not "
    "refined to feasibility",
}


@dataclass(frozen=True)
class LearnedBatch:
    """The learned stage (stages 1–3) of ``B`` moves.

    Attributes
    ----------
    starts, goals : ndarray of shape (B, n)
        Moves (m), from rest to rest.
    h, v : ndarray of shape (B, N) and (B, N, n)
        The kept plan of each move: periods (s), accelerations (m/s²).
    evaluation : Evaluation
        Its states, forces and constraints (numpy).
    scores : Scores
        Its verification figures.
    model : ndarray of int, shape (B,)
        Index into ``model_names`` of the proposal model that gave it.
    model_names : tuple of str
    candidate_cost, candidate_feasible : ndarray of shape (K, B)
        Every candidate's cost and verification outcome, per model.
    seconds : float
        Wall-clock of the stage for the whole batch (s).
    """

    starts: np.ndarray
    goals: np.ndarray
    h: np.ndarray
    v: np.ndarray
    evaluation: Evaluation
    scores: Scores
    model: np.ndarray
    model_names: tuple[str, ...]
    candidate_cost: np.ndarray
    candidate_feasible: np.ndarray
    seconds: float

    @property
    def n(self) -> int:
        return int(self.h.shape[0])

    @property
    def feasible(self) -> np.ndarray:
        return self.scores.feasible

    def trajectory(self, i: int) -> Trajectory:
        ev = self.evaluation
        return Trajectory(
            h=self.h[i].copy(),
            v=self.v[i].copy(),
            X=ev.X[i].copy(),
            Xd=ev.Xd[i].copy(),
            tau_start=ev.tau_start[i].copy(),
            tau_end=ev.tau_end[i].copy(),
            kappa=ev.kappa[i].copy(),
        )


@dataclass(frozen=True)
class MovePlan:
    """One move planned by the multi-stage planner (never ``None``: a failure is a status).

    Attributes
    ----------
    start, goal : tuple of float
        EE positions (m), at rest at both ends.
    stage : {"learned", "refined"}
        The stage that produced the plan.
    status : PlanStatus
        ``feasible`` (learned and verified), ALD's ``converged`` / ``max_iter`` /
        ``infeasible`` when refined, or ``infeasible`` (learned, not verified, not refined).
    model : str
        The proposal model of the learned plan (the warm start when refined).
    trajectory : Trajectory
    cost, cost_energy, cost_kinetic, cost_time : float
        Eq. 17 and its terms.
    violations, active : dict
        As :class:`~pkmpipe.result.PlanResult` (the same scoring code).
    worst_violation : float
        Worst scaled violation, final state aside (feasible: at most 1e-6).
    final_position_error, final_speed : float
        ``|X_N - X_T|`` (m) and ``|Ẋ_N|`` (m/s).
    learned_seconds : float
        The learned stage's wall-clock per move (its batch's time over its size).
    refine_seconds : float
        ALD's CPU seconds for this move (0 if not refined).
    learned_cost : float
        Cost of the learned plan (also when refined).
    learned_feasible : bool
        Whether the learned plan passed verification.
    n_outer, n_inner : int
        ALD's iterations (0 if not refined).
    ald : PlanResult or None
        ALD's result when refined.
    """

    start: tuple[float, ...]
    goal: tuple[float, ...]
    stage: str
    status: PlanStatus
    model: str
    trajectory: Trajectory
    cost: float
    cost_energy: float
    cost_kinetic: float
    cost_time: float
    violations: dict[str, float]
    active: dict[str, int]
    worst_violation: float
    final_position_error: float
    final_speed: float
    learned_seconds: float
    refine_seconds: float = 0.0
    learned_cost: float = math.nan
    learned_feasible: bool = False
    n_outer: int = 0
    n_inner: int = 0
    ald: PlanResult | None = field(default=None, repr=False)
    learned_trajectory: Trajectory | None = field(default=None, repr=False)

    @property
    def success(self) -> bool:
        return self.status in (PlanStatus.FEASIBLE, PlanStatus.CONVERGED)

    @property
    def message(self) -> str:
        return self.status.message

    @property
    def travel_time(self) -> float:
        return self.trajectory.travel_time

    @property
    def max_violation(self) -> float:
        """Worst entry of :attr:`violations` (final state included, as ALD's)."""
        return max(self.violations.values())

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures of the plan."""
        return {
            "start": list(self.start),
            "goal": list(self.goal),
            "stage": self.stage,
            "status": self.status.value,
            "message": self.message,
            "model": self.model,
            "cost": self.cost,
            "cost_energy": self.cost_energy,
            "cost_kinetic": self.cost_kinetic,
            "cost_time": self.cost_time,
            "travel_time": self.travel_time,
            "worst_violation": self.worst_violation,
            "violations": dict(self.violations),
            "active": dict(self.active),
            "final_position_error": self.final_position_error,
            "final_speed": self.final_speed,
            "learned_seconds": self.learned_seconds,
            "refine_seconds": self.refine_seconds,
            "learned_cost": self.learned_cost,
            "learned_feasible": self.learned_feasible,
            "n_outer": self.n_outer,
            "n_inner": self.n_inner,
        }


class MultiStagePlanner:
    """Propose, project, verify and refine (module docstring).

    Parameters
    ----------
    config : Config
        The problem the proposal models were trained for (machine, limits, cost, ``N``) and the
        planner's settings (``online``, ``solver`` for the refinement).
    proposals : mapping of str to Proposal
        The fitted proposal models, by kind.
    metadata : mapping, optional
        What training recorded (checking-split figures, …).
    default_models : sequence of str, optional
        The models that propose when a call does not say (default: all of ``proposals``).
    """

    def __init__(
        self,
        config: Config,
        proposals: dict[str, Proposal],
        metadata: dict[str, Any] | None = None,
        default_models: Sequence[str] | None = None,
    ) -> None:
        if not proposals:
            raise ConfigError("a multi-stage planner needs at least one proposal model")
        self.default_models = tuple(default_models or proposals)
        unknown = [m for m in self.default_models if m not in proposals]
        if unknown:
            raise ConfigError(f"default models {unknown} are not among {list(proposals)}")
        if config.machine.has_contact:
            raise ConfigError(
                "the online planner needs the decoupled dynamics without task contact "
                "(machine.C_v = machine.C_d = 0): its projection is exact only for Ẍ = v"
            )
        self.config = config
        self.proposals = dict(proposals)
        self.metadata = dict(metadata or {})
        self.tr = Transcription(config, (), False)
        self._bounds = self.tr.bounds()
        ws = config.workspace
        self._box = (np.asarray(ws.lower, dtype=float), np.asarray(ws.upper, dtype=float))

    @property
    def models(self) -> tuple[str, ...]:
        """Every fitted proposal model."""
        return tuple(self.proposals)

    @property
    def N(self) -> int:
        return self.config.problem.N

    # --- loading -------------------------------------------------------------------------------

    @classmethod
    def load(cls, model_dir: Path | str, config: Config | None = None) -> MultiStagePlanner:
        """The planner saved in ``model_dir/proposal`` (by ``pkm train``).

        With ``config``, its problem sections (machine, workspace, limits, cost, problem) must
        equal the ones the models were trained for: :class:`ConfigError` names the fields
        that differ. The planner then uses ``config``'s ``online`` and ``solver`` settings.
        """
        directory = model_directory(model_dir) / PROPOSAL_DIR
        doc = read_json(directory)
        try:
            trained = Config.from_dict(doc["config"])
        except (KeyError, ConfigError) as e:
            raise DataError(
                f"{directory}: the configuration it records cannot be read ({e})"
            ) from e
        if config is not None:
            from pkmpipe.dataset.generate import PROBLEM_SECTIONS

            old = {s: trained.to_dict()[s] for s in PROBLEM_SECTIONS}
            new = {s: config.to_dict()[s] for s in PROBLEM_SECTIONS}
            diffs = config_differences(old, new)
            if diffs:
                raise ConfigError(
                    f"--model {model_dir} was trained for another machine or problem "
                    f"({'; '.join(diffs)}): plan with its settings, or train a model for these"
                )
            run_config = trained.replace(online=config.online, solver=config.solver)
        else:
            run_config = trained
        basis = load_basis(directory, doc)
        proposals = {
            kind: load_proposal(
                kind,
                directory,
                basis,
                {**doc.get("models", {}).get(kind, {}), "files": doc.get("files")},
            )
            for kind in doc.get("order", [])
        }
        default = list(proposals) if run_config.online.ensemble else doc.get("selected")
        return cls(run_config, proposals, doc, default)

    # --- stages 1-3 -----------------------------------------------------------------------------

    def learned(self, starts: Any, goals: Any, models: Sequence[str] | None = None) -> LearnedBatch:
        """Stages 1–3 for ``B`` moves: ``starts``, ``goals`` ``(B, n)`` or ``(n,)`` (m)."""
        t0 = time.perf_counter()
        S, G = self.check_moves(starts, goals)
        names = self._model_names(models)
        inputs = move_inputs(S, G)
        K, B = len(names), S.shape[0]
        if K == 1:
            F, SS, GG = self.proposals[names[0]].predict(inputs), S, G
        else:
            F = np.concatenate([self.proposals[m].predict(inputs) for m in names])
            SS, GG = np.tile(S, (K, 1)), np.tile(G, (K, 1))
        h, v, ev, sc = self.project_and_verify(F, SS, GG)
        cost = sc.cost.reshape(K, B)
        feasible = sc.feasible.reshape(K, B)
        if K == 1:
            pick = np.zeros(B, dtype=int)
        else:
            worst = sc.worst_scaled_violation.reshape(K, B)
            pick = np.where(
                feasible.any(axis=0),
                np.where(feasible, cost, np.inf).argmin(axis=0),
                worst.argmin(axis=0),
            )
            rows = pick * B + np.arange(B)
            h, v, ev, sc = h[rows], v[rows], _take(ev, rows), _take_scores(sc, rows)
        return LearnedBatch(
            starts=S,
            goals=G,
            h=h,
            v=v,
            evaluation=ev,
            scores=sc,
            model=pick,
            model_names=names,
            candidate_cost=cost,
            candidate_feasible=feasible,
            seconds=time.perf_counter() - t0,
        )

    def project_and_verify(
        self, features: np.ndarray, starts: np.ndarray, goals: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, Evaluation, Scores]:
        """Stages 2–3 for encoded trajectories ``features`` ``(B, n_features)`` of moves
        ``starts``, ``goals`` ``(B, n)``: repaired, projected, verified."""
        cfg = self.config
        lim, on = cfg.limits, cfg.online
        (hlo, hhi), _ = self._bounds
        L, E = move_frame(starts, goals)
        u = E[:, :, 0]
        h, Xd = decode(features, starts, goals, self.N, lim.h_max, lim.v_max, E)
        Xd = repair.clamp_speed(Xd, lim.v_max, on.speed_margin)
        h = repair.fit_distance(h, Xd, L, u, hlo, hhi)
        data = BatchData.from_arrays(starts, goals)
        v = self._onto_goal(h, repair.accelerations(h, Xd), data)
        ev = evaluate(self.tr, h, v, data)
        sc = score(self.tr, h, v, data, ev)
        for _ in range(on.repair_rounds):
            if not sc.violations["force"].any():  # the worst violation is >= 0
                break
            bad = np.flatnonzero(sc.violations["force"] > 0.0)
            tmin, tmax = np.asarray(lim.tau_min), np.asarray(lim.tau_max)
            X, Xdb = ev.X[bad], ev.Xd[bad]
            rest = forces(
                self.tr, X[:, :-1], Xdb[:, :-1], X[:, 1:], Xdb[:, 1:], np.zeros_like(v[bad])
            )
            hb = repair.stretch_periods(
                h[bad], (ev.tau_start[bad], ev.tau_end[bad]), rest, tmin, tmax, on.force_margin, hhi
            )
            hb = repair.fit_distance(hb, Xdb, L[bad], u[bad], hlo, hhi)
            db = data.index(bad)
            vb = self._onto_goal(hb, repair.accelerations(hb, Xdb), db)
            evb = evaluate(self.tr, hb, vb, db)
            h[bad], v[bad] = hb, vb
            _put(ev, bad, evb)
            _put_scores(sc, bad, score(self.tr, hb, vb, db, evb))
        return h, v, ev, sc

    def _onto_goal(self, h: np.ndarray, v: np.ndarray, data: BatchData) -> np.ndarray:
        return np.asarray(project_to_goal(h, v, data.X0, data.Xd0, data.goal))

    # --- all stages ------------------------------------------------------------------------------

    def plan(
        self,
        starts: Any,
        goals: Any,
        refine: Refine = True,
        models: Sequence[str] | None = None,
    ) -> list[MovePlan]:
        """Plan ``B`` moves (``starts``, ``goals``: ``(B, n)`` or ``(n,)``, m).

        ``refine``: ``True`` runs ALD (warm-started from the learned plan) on the moves whose
        learned plan fails verification; ``"always"`` on every move; ``False`` never (the
        learned stage alone). ``models`` restricts the proposal models used.
        """
        if refine not in (True, False, "always"):
            raise ConfigError(f"refine = {refine!r} is not allowed; allowed: True, False, 'always'")
        lb = self.learned(starts, goals, models)
        per_move = lb.seconds / lb.n
        if refine == "always":
            todo = np.arange(lb.n)
        elif refine:
            todo = np.flatnonzero(~lb.feasible)
        else:
            todo = np.zeros(0, dtype=int)
        refined = self.refine(lb, todo)
        return [self._move(lb, i, per_move, refined.get(i)) for i in range(lb.n)]

    def refine(self, lb: LearnedBatch, rows: np.ndarray) -> dict[int, PlanResult]:
        """ALD warm-started from the learned plans of ``rows``; ``{row: result}``."""
        if rows.size == 0:
            return {}
        from pkmpipe.ald import solve_batch
        from pkmpipe.ocp.problem import make_problem

        problems = [make_problem(self.config, lb.starts[i], lb.goals[i]) for i in rows]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            results = solve_batch(problems, warm_start=[(lb.h[i], lb.v[i]) for i in rows])
        return {int(i): r for i, r in zip(rows, results, strict=True)}

    def _move(self, lb: LearnedBatch, i: int, per_move: float, ald: PlanResult | None) -> MovePlan:
        sc = lb.scores
        common: dict[str, Any] = {
            "start": tuple(float(x) for x in lb.starts[i]),
            "goal": tuple(float(x) for x in lb.goals[i]),
            "model": lb.model_names[int(lb.model[i])],
            "learned_seconds": per_move,
            "learned_cost": float(sc.cost[i]),
            "learned_feasible": bool(sc.feasible[i]),
        }
        if ald is None:
            return MovePlan(
                stage="learned",
                status=PlanStatus.FEASIBLE if sc.feasible[i] else PlanStatus.INFEASIBLE,
                trajectory=lb.trajectory(i),
                cost=float(sc.cost[i]),
                cost_energy=float(sc.cost_energy[i]),
                cost_kinetic=float(sc.cost_kinetic[i]),
                cost_time=float(sc.cost_time[i]),
                violations=sc.violations_of(i),
                active=sc.active_of(i),
                worst_violation=float(sc.worst_scaled_violation[i]),
                final_position_error=float(sc.final_position_error[i]),
                final_speed=float(sc.final_speed[i]),
                **common,
            )
        goal = common.pop("goal")
        return ald_move(ald, goal, "refined", learned_trajectory=lb.trajectory(i), **common)

    # --- input checks ----------------------------------------------------------------------------

    def check_moves(self, starts: Any, goals: Any) -> tuple[np.ndarray, np.ndarray]:
        """Starts and goals as ``(B, n)`` float arrays inside the workspace, else
        :class:`ConfigError` naming the move, the point and the box."""
        lo, hi = self._box
        n = lo.size
        out = []
        for name, P in (("starts", starts), ("goals", goals)):
            try:
                A = np.asarray(P, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise ConfigError(f"{name} must be numbers (m): {e}") from e
            A = A.reshape(1, -1) if A.ndim == 1 else A
            if A.ndim != 2 or A.shape[1] != n:
                raise ConfigError(f"{name} has shape {np.shape(P)}; expected (B, {n}) or ({n},)")
            out.append(A)
        S, G = out
        if S.shape != G.shape:
            raise ConfigError(f"starts {S.shape} and goals {G.shape} must have the same shape")
        if S.shape[0] == 0:
            raise ConfigError("starts and goals hold no move: give at least one")
        # both inside the box, in one test (NaN fails both comparisons: it counts as outside)
        if not ((np.minimum(S, G) >= lo) & (np.maximum(S, G) <= hi)).all():
            self._outside(S, G)
        return S, G

    def _outside(self, S: np.ndarray, G: np.ndarray) -> None:
        """:class:`ConfigError` naming the first start or goal outside the workspace."""
        ws = self.config.workspace
        lo, hi = self._box
        for name, A in (("starts", S), ("goals", G)):
            if not ((A >= lo) & (A <= hi)).all():
                bad = ~((A >= lo) & (A <= hi)).all(axis=1)
                i = int(np.flatnonzero(bad)[0])
                box = ", ".join(
                    f"{t} in [{l}, {u}]"
                    for t, l, u in zip(ws.names, ws.lower, ws.upper, strict=True)
                )
                units = ", ".join(sorted(set(self.config.machine.task_units)))
                raise ConfigError(
                    f"{name}[{i}] = {tuple(float(x) for x in A[i])} is outside the workspace "
                    f"{box} {units}"
                )

    def _model_names(self, models: Sequence[str] | None) -> tuple[str, ...]:
        if models is None:
            return self.default_models
        names = tuple(models)
        unknown = [m for m in names if m not in self.proposals]
        if unknown or not names:
            raise ConfigError(
                f"models = {list(names)}: {', '.join(unknown) or 'none given'}; this planner "
                f"has {', '.join(self.models)}"
            )
        return names


def ald_move(result: PlanResult, goal: Any, stage: str = "ald", **fields: Any) -> MovePlan:
    """An ALD result as a :class:`MovePlan` (stage ``refined`` from the planner, ``ald`` for a
    plain solve); ``fields`` fill the learned-stage entries (start, model, latencies, …)."""
    X, Xd = result.trajectory.X, result.trajectory.Xd
    fields.setdefault("start", tuple(float(x) for x in X[0]))
    fields.setdefault("model", "")
    fields.setdefault("learned_seconds", 0.0)
    return MovePlan(
        stage=stage,
        status=PlanStatus(result.status.value),
        trajectory=result.trajectory,
        cost=result.cost,
        cost_energy=result.cost_energy,
        cost_kinetic=result.cost_kinetic,
        cost_time=result.cost_time,
        violations=dict(result.violations),
        active=dict(result.active),
        worst_violation=max(v for k, v in result.violations.items() if k != "final_state"),
        final_position_error=float(np.sqrt(((X[-1] - np.asarray(goal)) ** 2).sum())),
        final_speed=float(np.sqrt((Xd[-1] ** 2).sum())),
        refine_seconds=result.cpu_seconds,
        n_outer=result.n_outer,
        n_inner=result.n_inner,
        ald=result,
        goal=tuple(float(x) for x in goal),
        **fields,
    )


def model_directory(path: Path | str) -> Path:
    """The model folder of ``path``: ``path`` itself when it holds ``proposal/``, or its
    ``model/`` subfolder (a run directory); else :class:`ArtifactError`."""
    p = Path(path)
    for candidate in (p, p / "model"):
        if (candidate / PROPOSAL_DIR).is_dir():
            return candidate
    raise ArtifactError(
        f"--model {p}: no proposal models in {p / PROPOSAL_DIR} or {p / 'model' / PROPOSAL_DIR}"
        " (train them with `pkm train`)"
    )


def _take(ev: Evaluation, rows: np.ndarray) -> Evaluation:
    return Evaluation(*(getattr(ev, f)[rows] for f in _EV_FIELDS))


def _put(ev: Evaluation, rows: np.ndarray, new: Evaluation) -> None:
    for f in _EV_FIELDS:
        getattr(ev, f)[rows] = getattr(new, f)


def _take_scores(sc: Scores, rows: np.ndarray) -> Scores:
    return Scores(
        sc.cost[rows],
        sc.cost_energy[rows],
        sc.cost_kinetic[rows],
        sc.cost_time[rows],
        {k: v[rows] for k, v in sc.violations.items()},
        {k: v[rows] for k, v in sc.active.items()},
        sc.final_position_error[rows],
        sc.final_speed[rows],
        sc.worst_scaled_violation[rows],
    )


def _put_scores(sc: Scores, rows: np.ndarray, new: Scores) -> None:
    for name in (
        "cost",
        "cost_energy",
        "cost_kinetic",
        "cost_time",
        "final_position_error",
        "final_speed",
        "worst_scaled_violation",
    ):
        getattr(sc, name)[rows] = getattr(new, name)
    for k in sc.violations:
        sc.violations[k][rows] = new.violations[k]
    for k in sc.active:
        sc.active[k][rows] = new.active[k]


_EV_FIELDS = (
    "X",
    "Xd",
    "tau_start",
    "tau_end",
    "kappa",
    "cost_energy",
    "cost_kinetic",
    "cost_time",
    "g",
    "s",
    "final",
)
