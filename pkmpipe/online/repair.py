"""Cheap exact repairs that turn a decoded proposal into a plan that reaches its goal inside the
limits, without optimizing (no ALD): the learned stage of SPEC §10 between "propose" and
"project".

A decoded proposal is a velocity profile ``Ẋ_0 … Ẋ_N`` (at rest at both ends) and periods
``h``; the accelerations follow as ``v_k = (Ẋ_{k+1} - Ẋ_k) / h_k``. Three repairs act on it:

- :func:`clamp_speed`: every velocity component into ``±(1 - margin) v_max`` (the velocity
  limit is on the samples, and the velocity is linear within a period, so this holds it
  everywhere);
- :func:`fit_distance`: the periods off their bounds scaled by one factor so that the distance
  covered along the move, ``Σ h_k (Ẋ_k + Ẋ_{k+1})·u / 2``, is exactly the move's length (time
  scaling at fixed velocities: speeds unchanged, accelerations divided by the factor), periods
  kept inside ``[h_min, h_max]``;
- :func:`stretch_periods`: a period whose forces exceed ``(1 - margin)`` of a limit is lengthened
  just enough that the inertial part ``tau - tau(v = 0)`` (which scales as ``1 / stretch`` at
  fixed velocities) fits; the distance is then fitted again.

What is left (the distance across the move, round-off) is removed by the exact projection of
SPEC §10 (:func:`pkmpipe.ocp.projection.project_to_goal`), which moves the final state onto the
goal at rest. Arrays: ``h`` ``(B, N)`` s, ``Xd`` ``(B, N+1, n)`` m/s, forces ``(B, N, m)`` N.
"""

from __future__ import annotations

import numpy as np

#: Rounds of the distance fit (each clips the periods that left their bounds).
FIT_ROUNDS = 4


def clamp_speed(Xd: np.ndarray, v_max: float, margin: float) -> np.ndarray:
    """Velocities with every component in ``±(1 - margin) v_max`` (m/s)."""
    lim = (1.0 - margin) * v_max
    return np.minimum(np.maximum(Xd, -lim), lim)


def accelerations(h: np.ndarray, Xd: np.ndarray) -> np.ndarray:
    """``v_k = (Ẋ_{k+1} - Ẋ_k) / h_k`` (m/s²), ``(B, N, n)``."""
    return (Xd[:, 1:] - Xd[:, :-1]) / h[..., None]


def fit_distance(
    h: np.ndarray, Xd: np.ndarray, length: np.ndarray, u: np.ndarray, h_lo: float, h_hi: float
) -> np.ndarray:
    """Periods ``(B, N)`` within ``[h_lo, h_hi]`` such that the distance covered along ``u``
    ``(B, n)`` by the velocity profile ``Xd`` is ``length`` ``(B,)`` (m), where the free periods
    can make it so (else as close as the bounds allow)."""
    sp = (Xd @ u[:, :, None])[..., 0]  # (B, N+1): speeds along u
    mean_speed = 0.5 * (sp[:, 1:] + sp[:, :-1])  # (B, N) along the move, m/s
    h = np.minimum(np.maximum(h, h_lo), h_hi)
    tiny = 1e-12 * np.maximum(length, 1.0)
    for _ in range(FIT_ROUNDS):
        covered = h * mean_speed
        total = covered.sum(axis=1)
        longer = (total < length)[:, None]  # the periods must grow
        # a period can move unless it sits on the bound in the direction it must go (every
        # period is within its bounds here: off that bound is free)
        free = h != np.where(longer, h_hi, h_lo)
        movable = (covered * free).sum(axis=1)
        ok = movable > tiny
        scale = np.maximum(
            np.where(ok, (length - (total - movable)) / np.where(ok, movable, 1.0), 1.0), 0.0
        )
        h = np.where(free, h * scale[:, None], h)
        if h.max() <= h_hi and h.min() >= h_lo:
            break  # no period left its bounds: the fit is exact
        h = np.minimum(np.maximum(h, h_lo), h_hi)
    return h


def stretch_periods(
    h: np.ndarray,
    tau: tuple[np.ndarray, ...],
    tau_rest: tuple[np.ndarray, ...],
    tau_min: np.ndarray,
    tau_max: np.ndarray,
    margin: float,
    h_hi: float,
) -> np.ndarray:
    """Periods lengthened so that every force fits ``(1 - margin)`` of its limits.

    ``tau`` holds the forces at both ends of every period, each ``(B, N, m)``; ``tau_rest``
    the same forces with zero acceleration (friction, Coriolis and gravity only). At fixed
    velocities a period ``s`` times longer divides the inertial part ``tau - tau_rest`` by
    ``s``; the smallest ``s >= 1`` that brings every end inside the limits is taken (periods
    capped at ``h_hi``).
    """
    hi = (1.0 - margin) * np.asarray(tau_max)
    lo = (1.0 - margin) * np.asarray(tau_min)
    need = np.ones_like(h)
    for t, t0 in zip(tau, tau_rest, strict=True):
        inertial = t - t0
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(inertial > 0, hi - t0, lo - t0)  # what the inertial part may use
            s = np.where(
                (t > hi) | (t < lo), inertial / np.where(room * inertial > 0, room, np.nan), 1.0
            )
        s = np.where(np.isfinite(s), s, 1.0)  # no room at all: stretching cannot help
        need = np.maximum(need, s.max(axis=-1))
    return np.minimum(h * need, np.maximum(h, h_hi))
