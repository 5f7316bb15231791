"""Online planning in closed loop: a learned planner drives the machine from start to goal.

At every sample ``k`` the planner maps the current state (and, for the goal-conditioned
variant, the goal) to actuator forces ``tau_k`` and a sampling period ``h_k`` (s). The force
is turned into the task acceleration it produces at that state (forward dynamics, SPEC §2);
the decoupling law (SPEC §3, Theorem 1) then holds that acceleration ``v_k`` over the period,
so the state advances by the OCP's own discrete dynamics (``problem.integrator``; the exact
step ``X + h Ẋ + ½ h² v`` by default). The period is clipped into ``[h_min, h_max]``. After
``N`` periods the rollout is scored with the OCP's cost (eq. 17) and constraints, exactly as an
ALD solution is, and its final state is compared with the goal.

Everything is vectorized over a batch of rollouts: the planner is called once per sample with
an ``(n, d)`` array, the contract of :meth:`pkmpipe.fuzzy.planner.OnlinePlanner.predict`.
A rollout whose state leaves the machine's reachable region (or whose planner returns
non-finite values) is marked ``diverged``; its figures are NaN and nothing warns.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError
from pkmpipe.machine.base import Machine
from pkmpipe.ocp.integrators import step
from pkmpipe.result import Trajectory

#: ``planner_fn(inputs)`` with ``inputs`` of shape ``(n, 2 d)`` or ``(n, 3 d)`` (physical
#: units, the pose, its rates [and the goal]: ``x, y, xd, yd`` [``, xT, yT``]) returns
#: ``(n, n_act + 1)``: the actuator forces and ``h`` (s).
PlannerFn = Callable[[np.ndarray], np.ndarray]

INPUT_KINDS = ("state", "state+goal")

#: Inequality kinds of the OCP a rollout is scored on (SPEC §4; no passages here).
ROLLOUT_KINDS = ("force", "velocity", "workspace", "conditioning", "travel_time")


@dataclass(frozen=True)
class Rollout:
    """One closed-loop rollout and its score against the OCP.

    Attributes
    ----------
    start, goal : tuple of float, (d,)
        Poses; the rollout starts at rest at ``start``.
    inputs : {"state", "state+goal"}
        What the planner was given at each sample.
    trajectory : Trajectory
        Periods ``h`` (s, clipped), accelerations ``v`` held by the decoupling law, states
        ``X``, ``Xd``, forces at both ends of every period, ``kappa``.
    predicted : ndarray of shape (N, n_act + 1)
        The planner's raw outputs (forces, ``h`` in s) before clipping.
    h_clipped : int
        Periods the planner predicted outside ``[h_min, h_max]``.
    diverged : bool
        The state left the reachable region or the planner returned non-finite values; the
        figures below are then NaN.
    final_position_error : float
        ``|X_N - X_T|`` (task units).
    final_speed : float
        ``|Ẋ_N|``; the OCP asks for rest.
    cost, cost_energy, cost_kinetic, cost_time : float
        The OCP's cost (eq. 17) and its terms along the rollout.
    violations : dict
        Worst scaled violation per inequality kind (:data:`ROLLOUT_KINDS`; 0 where met).
    max_violation : float
        The worst of ``violations``.
    """

    start: tuple[float, ...]
    goal: tuple[float, ...]
    inputs: str
    trajectory: Trajectory
    predicted: np.ndarray
    h_clipped: int
    diverged: bool
    final_position_error: float
    final_speed: float
    cost: float
    cost_energy: float
    cost_kinetic: float
    cost_time: float
    violations: dict[str, float] = field(default_factory=dict)
    max_violation: float = float("nan")

    @property
    def travel_time(self) -> float:
        """``Σ h_k`` (s)."""
        return self.trajectory.travel_time

    def summary(self) -> dict[str, Any]:
        """JSON-ready figures (floats may be NaN for a diverged rollout)."""
        return {
            "start": list(self.start),
            "goal": list(self.goal),
            "inputs": self.inputs,
            "diverged": self.diverged,
            "final_position_error": self.final_position_error,
            "final_speed": self.final_speed,
            "travel_time": self.travel_time,
            "cost": self.cost,
            "cost_energy": self.cost_energy,
            "cost_kinetic": self.cost_kinetic,
            "cost_time": self.cost_time,
            "max_violation": self.max_violation,
            "violations": dict(self.violations),
            "h_clipped": self.h_clipped,
        }


def acceleration_for_force(X: Any, Xd: Any, tau: Any, machine: Machine) -> Any:
    """The new control ``v`` (``(..., d)``) whose decoupling law applies ``tau``
    (:meth:`~pkmpipe.machine.base.Machine.control_for_force`).

    ``Ẍ = forward_dynamics(X, Ẋ, tau)`` and ``Ẍ = v - C_dec f_c(Ẋ)`` (eq. 19), so
    ``v = Ẍ + C_dec f_c(Ẋ)``; then ``decoupling_force(X, Ẋ, v) = tau``.
    """
    return machine.control_for_force(X, Xd, tau)


def closed_loop(
    planner_fn: PlannerFn,
    start: Sequence[float],
    goal: Sequence[float],
    config: Config,
    N: int | None = None,
    inputs: str = "state",
) -> Rollout:
    """Plan online in closed loop from rest at ``start`` towards ``goal`` for ``N`` periods.

    Parameters
    ----------
    planner_fn : callable
        ``(n, d) -> (n, 3)`` (see :data:`PlannerFn`), e.g. ``OnlinePlanner.predict``.
    start, goal : sequence of float, (d,)
        Poses in the machine's task coordinates.
    config : Config
        Machine, limits, cost and integrator; ``N`` defaults to ``problem.N``.
    inputs : {"state", "state+goal"}
        ``state``: the planner sees the pose and its rates (``x, y, xd, yd``); ``state+goal``
        adds the goal (``xT, yT``).
    """
    return closed_loop_batch(
        planner_fn, np.asarray([start], float), np.asarray([goal], float), config, N, inputs
    )[0]


def closed_loop_batch(
    planner_fn: PlannerFn,
    starts: np.ndarray,
    goals: np.ndarray,
    config: Config,
    N: int | None = None,
    inputs: str = "state",
) -> list[Rollout]:
    """:func:`closed_loop` for many start/goal pairs at once (``starts``, ``goals``: ``(B, d)``).

    The planner is called ``N`` times, each time with the rows that have not diverged.
    """
    plan = plan_online(planner_fn, starts, goals, config, N, inputs)
    return _score(plan)


@dataclass(frozen=True)
class OnlinePlan:
    """The raw closed loop of a batch of ``B`` rollouts (before scoring); NaN after divergence.

    ``h`` (B, N) s, ``v`` (B, N, d), ``X``, ``Xd`` (B, N+1, d), ``raw`` (B, N, n_act + 1)
    the planner's outputs, ``clipped`` (B,) periods clipped, ``alive`` (B,) not diverged.
    """

    config: Config
    inputs: str
    starts: np.ndarray
    goals: np.ndarray
    h: np.ndarray
    v: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    raw: np.ndarray
    clipped: np.ndarray
    alive: np.ndarray


def plan_online(
    planner_fn: PlannerFn,
    starts: np.ndarray,
    goals: np.ndarray,
    config: Config,
    N: int | None = None,
    inputs: str = "state",
) -> OnlinePlan:
    """Run the closed loop of :func:`closed_loop_batch` without scoring it (what an online
    planner costs: ``N`` queries and ``N`` forward-dynamics steps)."""
    if inputs not in INPUT_KINDS:
        raise ConfigError(f"inputs = {inputs!r} is not allowed; allowed: {', '.join(INPUT_KINDS)}")
    machine = config.machine
    d, n_out = machine.n_dof, machine.n_act + 1
    S = np.asarray(starts, dtype=np.float64).reshape(-1, d)
    G = np.asarray(goals, dtype=np.float64).reshape(-1, d)
    if S.shape != G.shape:
        raise ConfigError(f"starts {S.shape} and goals {G.shape} must have the same shape (B, {d})")
    if N is None:
        N = config.problem.N
    if N != config.problem.N:
        config = config.replace(problem=dataclasses.replace(config.problem, N=int(N)))
    machine, lim, pc = config.machine, config.limits, config.problem
    B = S.shape[0]
    X = np.full((B, N + 1, d), np.nan)
    Xd = np.full((B, N + 1, d), np.nan)
    v = np.full((B, N, d), np.nan)
    h = np.full((B, N), np.nan)
    raw = np.full((B, N, n_out), np.nan)
    X[:, 0], Xd[:, 0] = S, 0.0
    alive = _reachable(S, machine)
    clipped = np.zeros(B, dtype=int)
    for k in range(N):
        rows = np.flatnonzero(alive)
        if rows.size == 0:
            break
        Xk, Xdk = X[rows, k], Xd[rows, k]
        feats = [Xk, Xdk] if inputs == "state" else [Xk, Xdk, G[rows]]
        out = np.asarray(planner_fn(np.concatenate(feats, axis=1)), dtype=np.float64)
        if out.shape != (rows.size, n_out):
            raise ConfigError(
                f"the planner returned shape {out.shape} for {rows.size} inputs; expected "
                f"(n, {n_out}): {', '.join(machine.actuator_names)}, h (s)"
            )
        raw[rows, k] = out
        ok = np.asarray(np.isfinite(out).all(axis=1))
        hk = np.clip(out[:, -1], lim.h_min, lim.h_max)
        clipped[rows] += ok & (hk != out[:, -1])
        tau = np.where(ok[:, None], out[:, :-1], 0.0)
        vk = acceleration_for_force(Xk, Xdk, tau, machine)
        hk = np.where(ok, hk, lim.h_min)
        Xn, Xdn = step(Xk, Xdk, vk, hk, machine, pc.integrator, pc.substeps)
        good = ok & np.isfinite(vk).all(axis=1) & _reachable(Xn, machine) & np.isfinite(Xdn).all(1)
        keep = rows[good]
        v[keep, k], h[keep, k] = vk[good], hk[good]
        X[keep, k + 1], Xd[keep, k + 1] = Xn[good], Xdn[good]
        alive[rows[~good]] = False
    return OnlinePlan(config, inputs, S, G, h, v, X, Xd, raw, clipped, alive)


def _reachable(X: np.ndarray, machine: Machine) -> np.ndarray:
    """Rows of ``X`` (``(B, d)``) that are finite and reachable in the machine's working mode
    (``reach_margin > 0``: inverse kinematics and dynamics are defined there)."""
    finite = np.isfinite(X).all(axis=1)
    with np.errstate(invalid="ignore"):
        inside = np.asarray(machine.reach_margin(np.where(finite[:, None], X, 0.0))) > 0.0
    return finite & inside


def _score(plan: OnlinePlan) -> list[Rollout]:
    """Cost, constraints and final error of every rollout, with the OCP's own transcription."""
    config, inputs, S, G = plan.config, plan.inputs, plan.starts, plan.goals
    X, Xd, v, h, raw = plan.X, plan.Xd, plan.v, plan.h, plan.raw
    clipped, alive = plan.clipped, plan.alive
    import torch

    from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription, evaluate
    from pkmpipe.threads import torch_single_thread

    B, N = h.shape
    tr = Transcription(config, (), False)
    layout = tr.layout()
    nan = float("nan")
    scored: dict[int, dict[str, Any]] = {}
    rows = np.flatnonzero(alive)
    if rows.size:
        d = config.machine.n_dof
        data = BatchData(
            torch.tensor(S[rows], dtype=DTYPE),
            torch.zeros((rows.size, d), dtype=DTYPE),
            torch.tensor(G[rows], dtype=DTYPE),
            torch.zeros((rows.size, 0, d), dtype=DTYPE),
        )
        with torch_single_thread(), torch.no_grad():
            ev = evaluate(
                tr, torch.tensor(h[rows], dtype=DTYPE), torch.tensor(v[rows], dtype=DTYPE), data
            )
        g = ev.g.numpy()
        for j, r in enumerate(rows.tolist()):
            viol = {
                kind: float(np.clip(g[j, layout.ineq[kind]], 0.0, None).max(initial=0.0))
                for kind in ROLLOUT_KINDS
            }
            scored[r] = {
                "X": ev.X[j].numpy().copy(),
                "Xd": ev.Xd[j].numpy().copy(),
                "tau_start": ev.tau_start[j].numpy().copy(),
                "tau_end": ev.tau_end[j].numpy().copy(),
                "kappa": ev.kappa[j].numpy().copy(),
                "cost_energy": float(ev.cost_energy[j]),
                "cost_kinetic": float(ev.cost_kinetic[j]),
                "cost_time": float(ev.cost_time[j]),
                "violations": viol,
            }
    out: list[Rollout] = []
    for r in range(B):
        s = scored.get(int(r))
        if s is None:
            traj = Trajectory(
                h=h[r].copy(),
                v=v[r].copy(),
                X=X[r].copy(),
                Xd=Xd[r].copy(),
                tau_start=raw[r, :, :-1].copy(),
                tau_end=np.full((N, raw.shape[2] - 1), nan),
                kappa=np.full(N + 1, nan),
            )
            out.append(
                Rollout(
                    tuple(float(c) for c in S[r]),
                    tuple(float(c) for c in G[r]),
                    inputs,
                    traj,
                    raw[r].copy(),
                    int(clipped[r]),
                    True,
                    nan,
                    nan,
                    nan,
                    nan,
                    nan,
                    nan,
                    {kind: nan for kind in ROLLOUT_KINDS},
                    nan,
                )
            )
            continue
        traj = Trajectory(
            h=h[r].copy(),
            v=v[r].copy(),
            X=s["X"],
            Xd=s["Xd"],
            tau_start=s["tau_start"],
            tau_end=s["tau_end"],
            kappa=s["kappa"],
        )
        cost = s["cost_energy"] + s["cost_kinetic"] + s["cost_time"]
        out.append(
            Rollout(
                start=tuple(float(c) for c in S[r]),
                goal=tuple(float(c) for c in G[r]),
                inputs=inputs,
                trajectory=traj,
                predicted=raw[r].copy(),
                h_clipped=int(clipped[r]),
                diverged=False,
                final_position_error=float(np.hypot.reduce(s["X"][-1] - G[r])),
                final_speed=float(np.hypot.reduce(s["Xd"][-1])),
                cost=float(cost),
                cost_energy=s["cost_energy"],
                cost_kinetic=s["cost_kinetic"],
                cost_time=s["cost_time"],
                violations=s["violations"],
                max_violation=max(s["violations"].values()),
            )
        )
    return out
