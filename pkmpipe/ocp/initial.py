"""Initial guess (SPEC §5): a discrete trapezoidal speed profile along the polyline
start → passages → goal, with equal periods chosen so that the guess respects ``v_max`` and
the force-limited acceleration (and never exceeds ``T_max``).

The profile is built in discrete terms: the speed is piecewise linear over the samples (ramps
of ``r`` periods), which the exact integrator reproduces, so on a straight line the guess
reaches the goal exactly and its projection changes nothing.
"""

from __future__ import annotations

import numpy as np

from pkmpipe.machine.dynamics import mass_matrix
from pkmpipe.machine.kinematics import slope_terms
from pkmpipe.ocp.problem import PlanningProblem

#: Fraction of the force-limited acceleration the guess may use.
ACCEL_MARGIN = 0.6
#: Fraction of v_max the guess may use.
SPEED_MARGIN = 0.95


def force_limited_acceleration(problem: PlanningProblem, u: np.ndarray, x: np.ndarray) -> float:
    """Largest acceleration (m/s²) along the unit direction ``u`` that the force limits allow at
    the positions ``x`` (m, ``(n,)``), friction at ``v_max`` deducted; ``u`` is ``(2,)``."""
    cfg = problem.config
    m = cfg.machine
    p, q = slope_terms(x, m)
    M = mass_matrix(x, m)
    F = M @ u  # (n, 2): task force per unit acceleration
    det = p - q
    tau = np.stack([(F[:, 0] - q * F[:, 1]) / det, (p * F[:, 1] - F[:, 0]) / det], -1)
    qd_max = cfg.limits.v_max * (np.abs(np.stack([p, q], -1)) + 1.0)
    room = np.minimum(np.abs(cfg.limits.tau_max), np.abs(cfg.limits.tau_min)) - (
        m.F_c + m.F_v * qd_max
    )
    room = np.maximum(room, 0.05 * np.abs(cfg.limits.tau_max))
    with np.errstate(divide="ignore"):
        a = np.min(room / np.maximum(np.abs(tau), 1e-12))
    return float(min(a, cfg.limits.a_max))


def _profile(N: int, r: int) -> np.ndarray:
    """Normalized speed at samples ``0 … N`` for ramps of ``r`` periods, ``(N+1,)``."""
    k = np.arange(N + 1, dtype=float)
    return np.minimum(1.0, np.minimum(k / r, (N - k) / r))


def initial_guess(problem: PlanningProblem) -> tuple[np.ndarray, np.ndarray]:
    """Periods ``h`` (s, ``(N,)``) and accelerations ``v`` (m/s², ``(N, 2)``) of the guess."""
    cfg = problem.config
    lim = cfg.limits
    N = problem.N
    pts = np.array([problem.start, *problem.passages, problem.goal], dtype=float)
    seg = np.diff(pts, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    D = float(seg_len.sum())
    if D <= 1e-12:  # closed move with no passages: stay at rest
        h0 = problem.fixed_period or max(lim.h_min, min(lim.h_max, lim.T_max / N))
        return np.full(N, h0), np.zeros((N, 2))
    dirs = seg / np.maximum(seg_len, 1e-12)[:, None]
    # speed limit along the path: every axis within v_max
    v_path = SPEED_MARGIN * lim.v_max / float(np.max(np.abs(dirs)))
    a_path = ACCEL_MARGIN * min(force_limited_acceleration(problem, d, pts[:, 0]) for d in dirs)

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
    v = np.clip(v, -lim.a_max, lim.a_max)
    return np.full(N, h0), v
