"""Initial guess (SPEC §5): a discrete trapezoidal speed profile along the polyline
start → passages → goal (with detours where a straight segment would cross a singularity,
:mod:`pkmpipe.ocp.detour`), with equal periods chosen so that the guess respects ``v_max`` and
the force-limited acceleration (and never exceeds ``T_max``).

The profile is built in discrete terms: the speed is piecewise linear over the samples (ramps
of ``r`` periods), which the exact integrator reproduces, so on a straight line the guess
reaches the goal exactly and its projection changes nothing.
"""

from __future__ import annotations

import numpy as np

from pkmpipe.ocp.detour import route
from pkmpipe.ocp.problem import PlanningProblem

#: Fraction of the force-limited acceleration the guess may use.
ACCEL_MARGIN = 0.6
#: Fraction of v_max the guess may use.
SPEED_MARGIN = 0.95


def force_limited_acceleration(problem: PlanningProblem, u: np.ndarray, X: np.ndarray) -> float:
    """Largest acceleration along the unit direction ``u`` (``(n,)``) that the force limits
    allow at the poses ``X`` (``(k, n)``): ``tau = J^{-T} M u`` per unit acceleration, against
    the limits less the friction at the velocity limits (``|q̇| <= |J| v_max``)."""
    cfg = problem.config
    machine = cfg.machine
    M = machine.mass_matrix(X)
    F = M @ u  # (k, n): task force per unit acceleration
    tau = machine.task_to_actuator(X, F)
    absJ = np.abs(machine.jacobian(X))
    vlim = cfg.limits.velocity_limits(machine)
    if all(v == vlim[0] for v in vlim):
        qd_max = vlim[0] * absJ.sum(-1)
    else:
        qd_max = absJ @ np.asarray(vlim)
    room = np.minimum(np.abs(cfg.limits.tau_max), np.abs(cfg.limits.tau_min)) - (
        machine.friction_bound(qd_max)
    )
    room = np.maximum(room, 0.05 * np.abs(cfg.limits.tau_max))
    with np.errstate(divide="ignore"):
        a = np.min(room / np.maximum(np.abs(tau), 1e-12))
    return float(min(a, *cfg.limits.acceleration_limits(machine)))


def _profile(N: int, r: int) -> np.ndarray:
    """Normalized speed at samples ``0 … N`` for ramps of ``r`` periods, ``(N+1,)``."""
    k = np.arange(N + 1, dtype=float)
    return np.minimum(1.0, np.minimum(k / r, (N - k) / r))


def initial_guess(problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray]:
    """Periods ``h`` (s, ``(N,)``) and accelerations ``v`` (``(N, n)``) of the guess."""
    cfg = problem.config
    lim = cfg.limits
    machine = cfg.machine
    N = problem.N
    # the polyline, with detours where a straight segment would cross a singularity
    pts = route(cfg, np.array([problem.start, *problem.passages, problem.goal], dtype=float))
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot.reduce(seg, axis=-1)
    D = float(seg_len.sum())
    if D <= 1e-12:  # closed move with no passages: stay at rest
        h0 = problem.fixed_period or max(lim.h_min, min(lim.h_max, lim.T_max / N))
        return np.full(N, h0), np.zeros((N, machine.n_dof))
    dirs = seg / np.maximum(seg_len, 1e-12)[:, None]
    # speed limit along the path: every axis within its velocity limit
    vlim = lim.velocity_limits(machine)
    if all(v == vlim[0] for v in vlim):
        v_path = SPEED_MARGIN * vlim[0] / float(np.max(np.abs(dirs)))
    else:
        with np.errstate(divide="ignore"):
            v_path = SPEED_MARGIN * float(np.min(np.asarray(vlim) / np.abs(dirs)))
    a_path = ACCEL_MARGIN * min(force_limited_acceleration(problem, d, pts) for d in dirs)

    def needed_h(r: int) -> float:
        area = N - r  # ∫ of the normalized profile, in periods
        return max(D / (v_path * area), float(np.sqrt(D / (a_path * r * area))))

    fixed = problem.fixed_period
    # the ramp that needs the shortest periods; with frozen periods, the one with most margin
    r = min(range(1, N // 2 + 1), key=needed_h)
    h0 = fixed if fixed is not None else min(max(needed_h(r), lim.h_min), lim.h_max, lim.T_max / N)
    speed = D / (h0 * (N - r)) * _profile(N, r)  # (N+1,) m/s
    # arc length at each sample (trapezoid rule = exact for piecewise-linear speed)
    s = np.concatenate([[0.0], np.cumsum(0.5 * h0 * (speed[1:] + speed[:-1]))])
    bounds = np.concatenate([[0.0], np.cumsum(seg_len)])
    which = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, len(dirs) - 1)
    Xd = speed[:, None] * dirs[which]
    Xd[0] = problem.start_velocity
    Xd[-1] = 0.0
    v = np.diff(Xd, axis=0) / h0
    amax = np.asarray(lim.acceleration_limits(machine))
    v = np.clip(v, -amax, amax)
    return np.full(N, h0), v
