"""Initial guess (SPEC §5): a discrete trapezoidal speed profile along the polyline
start → passages → goal (with detours where a straight segment would cross a singularity,
:mod:`pkmpipe.ocp.detour`), with equal periods chosen so that the guess respects ``v_max`` and
the force-limited acceleration (and never exceeds ``T_max``).

The profile is built in discrete terms: the speed is piecewise linear over the samples (ramps
of ``r`` periods), which the exact integrator reproduces, so on a straight line the guess
reaches the goal exactly and its projection changes nothing.

``solver.initial = "cruise"`` (the Gough–Stewart platform's default) replaces the equal periods
of a straight move from rest by the time-optimal trapezoid at the same margins, with unequal
periods: short ramps at the acceleration limit and long periods cruising at the speed limit
(:func:`cruise_guess`), the shape of that machine's optima.
"""

from __future__ import annotations

import math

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


def path_limits(problem: PlanningProblem, pts: np.ndarray, dirs: np.ndarray) -> tuple[float, float]:
    """The guess's speed (m/s) and acceleration (m/s²) along the polyline ``pts`` ``(k, n)``
    with unit segment directions ``dirs`` ``(k - 1, n)``: ``SPEED_MARGIN`` of the speed at
    which every axis meets its velocity limit, ``ACCEL_MARGIN`` of the force-limited
    acceleration (:func:`force_limited_acceleration`)."""
    lim, machine = problem.config.limits, problem.config.machine
    vlim = lim.velocity_limits(machine)
    if all(v == vlim[0] for v in vlim):
        v_path = SPEED_MARGIN * vlim[0] / float(np.max(np.abs(dirs)))
    else:
        with np.errstate(divide="ignore"):
            v_path = SPEED_MARGIN * float(np.min(np.asarray(vlim) / np.abs(dirs)))
    a_path = ACCEL_MARGIN * min(force_limited_acceleration(problem, d, pts) for d in dirs)
    return v_path, a_path


#: Rounds of lowering the cruise guess's ramp acceleration (by ``CRUISE_BACKOFF`` each) until
#: its forces, gravity and velocity terms included, are within the limits.
CRUISE_ROUNDS = 8
CRUISE_BACKOFF = 0.8
#: The cruise guess's cruise periods are the fewest at most this fraction of ``h_max`` each:
#: the platform's optima spend their periods on the ramps (where the forces change) and cover
#: the cruise with a few long ones.
CRUISE_FILL = 0.8


def cruise_guess(
    problem: PlanningProblem, pts: np.ndarray, v_path: float, a_path: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The time-optimal trapezoid from rest to rest along the segment ``pts`` ``(2, n)`` at
    speed ``v_path`` and acceleration ``a_path``: the fewest cruise periods at ``v_path`` of at
    most ``CRUISE_FILL h_max`` each, the others split between the two ramps (fewer ramp periods
    where one would fall below ``h_min``); constant acceleration per period, so the exact integrator reaches the goal at
    rest. Where its forces at the ends of the periods (the machine's inverse dynamics, gravity
    included) break the limits the acceleration is lowered (:data:`CRUISE_ROUNDS`). ``None``
    where it does not fit (no cruise: a short move; a cruise period above ``h_max``; a travel
    time above ``T_max``); the caller then takes the equal periods."""
    cfg = problem.config
    machine = cfg.machine
    for _ in range(CRUISE_ROUNDS):
        guess = _trapezoid(problem, pts, v_path, a_path)
        if guess is None:
            return None
        h, v, X, Xd = guess
        tau = np.concatenate(
            [
                np.asarray(machine.decoupling_force(X[:-1], Xd[:-1], v), dtype=float),
                np.asarray(machine.decoupling_force(X[1:], Xd[1:], v), dtype=float),
            ]
        )
        if np.all(tau <= np.asarray(cfg.limits.tau_max)) and np.all(
            tau >= np.asarray(cfg.limits.tau_min)
        ):
            break
        a_path *= CRUISE_BACKOFF
    return h, v


def _trapezoid(
    problem: PlanningProblem, pts: np.ndarray, v_path: float, a_path: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`cruise_guess`'s profile for one acceleration: ``h`` ``(N,)``, ``v`` ``(N, n)``
    and the poses and velocities at the samples ``(N+1, n)``, or ``None``."""
    lim, N = problem.config.limits, problem.N
    D = float(np.hypot.reduce(pts[1] - pts[0]))
    u = (pts[1] - pts[0]) / D
    t_ramp = v_path / a_path  # s, each ramp
    t_cruise = D / v_path - t_ramp
    if t_cruise <= 0.0 or 2.0 * t_ramp + t_cruise > lim.T_max:
        return None
    r = max(1, (N - math.ceil(t_cruise / (CRUISE_FILL * lim.h_max))) // 2)
    while r > 1 and t_ramp / r < lim.h_min:
        r -= 1
    n_cruise = N - 2 * r
    if n_cruise < 1 or t_cruise / n_cruise > lim.h_max or t_ramp / r < lim.h_min:
        return None
    h = np.concatenate([np.full(r, t_ramp / r), np.full(n_cruise, t_cruise / n_cruise)])
    h = np.concatenate([h, np.full(r, t_ramp / r)])
    a = np.concatenate([np.full(r, a_path), np.zeros(n_cruise), np.full(r, -a_path)])
    # arc length and speed at the samples, exact for constant acceleration per period
    speed = np.concatenate([[0.0], np.cumsum(h * a)])
    arc = np.concatenate([[0.0], np.cumsum(h * speed[:-1] + 0.5 * h * h * a)])
    return h, a[:, None] * u, pts[0] + arc[:, None] * u, speed[:, None] * u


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
    v_path, a_path = path_limits(problem, pts, dirs)
    at_rest = not np.any(np.asarray(problem.start_velocity))
    if cfg.solver.initial == "cruise" and len(pts) == 2 and at_rest and not problem.energy_only:
        cruise = cruise_guess(problem, pts, v_path, a_path)
        if cruise is not None:
            return cruise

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
