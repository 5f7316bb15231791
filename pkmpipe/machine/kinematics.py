"""Kinematics of the biglide (SPEC §1): IK, FK, Jacobian, its x-derivative, condition number.

Conventions: EE position ``X = (x, y)`` in m with shape ``(..., 2)``; joint positions
``q = (y1, y2)`` (slider heights on the rails at ``x = +R`` and ``x = -R``) in m, shape
``(..., 2)``. The sliders sit above the EE (``y_i = y + s_i``). Every function works on numpy
arrays and torch tensors (autograd passes through) and broadcasts over leading axes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from pkmpipe.exceptions import KinematicsError
from pkmpipe.machine._array import constant, namespace, stack_last

if TYPE_CHECKING:
    from pkmpipe.machine.biglide import Biglide


def leg_offsets(x: Any, machine: Biglide) -> tuple[Any, Any]:
    """Horizontal leg offsets ``a1 = x + r - R``, ``a2 = x - r + R`` (m), each shape ``x.shape``."""
    d = machine.R - machine.r
    return x - d, x + d


def leg_offsets_stacked(xp: Any, x: Any, machine: Biglide) -> Any:
    """:func:`leg_offsets` stacked, ``(2, *x.shape)`` (m): one array operation for both legs
    (``x + (r - R)`` is ``x - (R - r)`` to the bit)."""
    d = machine.R - machine.r
    offsets = constant(xp, [-d, d], x)
    ndim = getattr(x, "ndim", 0)
    return x + offsets if ndim == 0 else x[None] + offsets.reshape((2,) + (1,) * ndim)


def slope_terms(x: Any, machine: Biglide) -> tuple[Any, Any]:
    """Jacobian entries ``p = -a1/s1`` and ``q = -a2/s2`` (dimensionless), shape ``x.shape``.

    ``s_i = sqrt(L² - a_i²)`` is the vertical extent of leg ``i``; ``p`` and ``q`` blow up at a
    type-1 singularity (``|a_i| = L``). Both legs in one pass (:func:`leg_offsets_stacked`).
    """
    xp = namespace(x)
    a = leg_offsets_stacked(xp, x, machine)
    pq = -a / xp.sqrt(machine.L**2 - a * a)
    return pq[0], pq[1]


def inverse_kinematics(X: Any, machine: Biglide) -> Any:
    """Slider positions ``q = (y1, y2)`` (m), shape ``(..., 2)``, of EE positions ``X`` (m).

    Raises :class:`KinematicsError` (numpy input) where a leg cannot reach: ``|a_i| >= L``.
    """
    xp = namespace(X)
    x, y = X[..., 0], X[..., 1]
    a1, a2 = leg_offsets(x, machine)
    L2 = machine.L**2
    if xp is np:
        worst = np.maximum(np.abs(a1), np.abs(a2))
        if np.any(worst >= machine.L):
            raise KinematicsError(
                f"EE x = {float(np.asarray(x).flat[int(np.argmax(worst))]):.4f} m is out of "
                f"reach: a leg would need |a_i| = {float(np.max(worst)):.4f} m >= L = {machine.L}"
            )
    return stack_last(xp, [y + xp.sqrt(L2 - a1 * a1), y + xp.sqrt(L2 - a2 * a2)])


def forward_kinematics(q: Any, machine: Biglide) -> np.ndarray:
    """EE position ``X`` (m), shape ``(..., 2)``, of slider positions ``q`` (m) (numpy).

    Intersects the circles of radius ``L`` about ``(R - r, y1)`` and ``(r - R, y2)`` and keeps the
    lower point (sliders above the EE). Raises :class:`KinematicsError` where they do not meet.
    """
    q = np.asarray(q, dtype=float)
    d = machine.R - machine.r
    y1, y2 = q[..., 0], q[..., 1]
    dx, dy = -2.0 * d, y2 - y1
    dist = np.hypot(dx, dy)
    half2 = machine.L**2 - 0.25 * dist**2
    if np.any(half2 < 0.0):
        raise KinematicsError(
            f"no EE position for sliders q = {q.reshape(-1, 2)[int(np.argmin(half2.ravel()))]}: "
            f"their distance {float(np.max(dist)):.4f} m exceeds 2 L = {2 * machine.L}"
        )
    h = np.sqrt(half2)
    # unit normal to C1->C2 with negative y component: the lower intersection
    nx, ny = -dy / dist, dx / dist
    x = 0.0 + h * nx  # midpoint x of (d, y1) and (-d, y2) is 0
    y = 0.5 * (y1 + y2) + h * ny
    X = np.stack([x, y], axis=-1)
    if np.any(y >= np.minimum(y1, y2)):
        raise KinematicsError(f"q = {q} puts the EE above a slider (other assembly branch)")
    return X


def jacobian(x: Any, machine: Biglide) -> Any:
    """Jacobian ``J = [[p, 1], [q, 1]]`` with ``q̇ = J Ẋ``, shape ``(..., 2, 2)``; depends on x only."""
    xp = namespace(x)
    p, q = slope_terms(x, machine)
    one = xp.ones_like(p)
    return xp.stack([stack_last(xp, [p, one]), stack_last(xp, [q, one])], -2)


def jacobian_dx(x: Any, machine: Biglide) -> Any:
    """``dJ/dx`` (1/m), shape ``(..., 2, 2)``: ``dp/dx = -L²/s1³``, ``dq/dx = -L²/s2³``; ``dJ/dy = 0``."""
    xp = namespace(x)
    a1, a2 = leg_offsets(x, machine)
    L2 = machine.L**2
    s1 = xp.sqrt(L2 - a1 * a1)
    s2 = xp.sqrt(L2 - a2 * a2)
    zero = xp.zeros_like(x)
    dp, dq = -L2 / s1**3, -L2 / s2**3
    return xp.stack([stack_last(xp, [dp, zero]), stack_last(xp, [dq, zero])], -2)


def joint_velocity(x: Any, Xd: Any, machine: Biglide) -> Any:
    """Slider velocities ``q̇ = J(x) Ẋ`` (m/s), shape ``(..., 2)``."""
    xp = namespace(x, Xd)
    p, q = slope_terms(x, machine)
    return stack_last(xp, [p * Xd[..., 0] + Xd[..., 1], q * Xd[..., 0] + Xd[..., 1]])


def condition_number(x: Any, machine: Biglide) -> Any:
    """2-norm condition number ``kappa = sigma_max / sigma_min`` of ``J`` (closed form, SPEC App. A).

    ``A = p² + q² + 2``, ``B = (p² + q²)² + 8 p q + 4``, ``kappa = sqrt((A + √B) / (A − √B))``;
    infinite at a type-2 singularity (``p = q``). Shape ``x.shape``.
    """
    xp = namespace(x)
    p, q = slope_terms(x, machine)
    s = p * p + q * q
    A = s + 2.0
    sqrtB = xp.sqrt(s * s + 8.0 * p * q + 4.0)
    # A - sqrt(B) = 4 (p - q)^2 / (A + sqrt(B)) exactly; this form avoids the cancellation.
    return (A + sqrtB) / (2.0 * xp.abs(p - q))
