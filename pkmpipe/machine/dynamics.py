"""Rigid-body dynamics of the biglide in task coordinates (SPEC §2).

Bodies: EE point mass ``m_ee`` at ``X``; per leg a uniform rod ``m_leg`` from the slider ``B_i``
to the EE attachment ``A_i``; per rail a slider point mass ``m_s``. ``T = ½ Ẋᵀ M(x) Ẋ``.
Shapes: ``X, Xd, Xdd`` are ``(..., 2)`` in m, m/s, m/s²; forces in N; ``M`` is ``(..., 2, 2)``
in kg. Every function works on numpy arrays and torch tensors and broadcasts over leading axes.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from pkmpipe.machine._array import constant, first_to_last, flip_first, namespace, stack_last
from pkmpipe.machine.kinematics import jacobian_dx, leg_offsets_stacked, slope_terms

if TYPE_CHECKING:
    from pkmpipe.machine.biglide import Biglide


def _sym2(xp: Any, m11: Any, m12: Any, m22: Any) -> Any:
    return xp.stack([stack_last(xp, [m11, m12]), stack_last(xp, [m12, m22])], -2)


def mass_matrix(x: Any, machine: Biglide) -> Any:
    """Task-space mass matrix ``M(x)`` (kg), shape ``(..., 2, 2)``."""
    xp = namespace(x)
    p, q = slope_terms(x, machine)
    m = machine
    m11 = m.m_ee + 2.0 * m.m_leg / 3.0 + (m.m_s + m.m_leg / 3.0) * (p * p + q * q)
    m12 = (m.m_s + m.m_leg / 2.0) * (p + q)
    m22 = (m.m_ee + 2.0 * m.m_s + 2.0 * m.m_leg) * xp.ones_like(p)
    return _sym2(xp, m11, m12, m22)


def mass_matrix_dx(x: Any, machine: Biglide) -> Any:
    """``dM/dx`` (kg/m), shape ``(..., 2, 2)``; ``M`` does not depend on ``y``."""
    xp = namespace(x)
    p, q = slope_terms(x, machine)
    dJ = jacobian_dx(x, machine)
    dp, dq = dJ[..., 0, 0], dJ[..., 1, 0]
    m = machine
    d11 = (m.m_s + m.m_leg / 3.0) * 2.0 * (p * dp + q * dq)
    d12 = (m.m_s + m.m_leg / 2.0) * (dp + dq)
    return _sym2(xp, d11, d12, xp.zeros_like(p))


def kinetic_energy(X: Any, Xd: Any, machine: Biglide) -> Any:
    """``T = ½ Ẋᵀ M Ẋ`` (J), shape ``X.shape[:-1]``."""
    M = mass_matrix(X[..., 0], machine)
    return 0.5 * ((M @ Xd[..., None])[..., 0] * Xd).sum(-1)


def coriolis(X: Any, Xd: Any, machine: Biglide) -> Any:
    """Centrifugal/Coriolis force ``c = ẋ M' Ẋ - ½ [Ẋᵀ M' Ẋ, 0]`` (N), shape ``(..., 2)``."""
    xp = namespace(X, Xd)
    dM = mass_matrix_dx(X[..., 0], machine)
    dMXd = (dM @ Xd[..., None])[..., 0]
    quad = (dMXd * Xd).sum(-1)
    xd = Xd[..., 0:1]
    return xd * dMXd - 0.5 * stack_last(xp, [quad, xp.zeros_like(quad)])


def gravity(X: Any, machine: Biglide) -> Any:
    """Generalized gravity force ``G = ∂V/∂X`` (N), shape ``(..., 2)``; zero for ``g_y = 0``."""
    xp = namespace(X)
    m = machine
    p, q = slope_terms(X[..., 0], machine)
    k = m.m_s + m.m_leg / 2.0
    gx = -m.g_y * k * (p + q)
    gy = -m.g_y * (m.m_ee + m.m_leg + 2.0 * k) * xp.ones_like(p)
    return stack_last(xp, [gx, gy])


def _smooth_sign(xp: Any, v: Any, eps: float) -> Any:
    return (2.0 / math.pi) * xp.arctan(v / eps)


def joint_friction(qd: Any, machine: Biglide) -> Any:
    """Viscous + smoothed dry friction ``F_v q̇ + F_c (2/π) atan(q̇/eps_f)`` (N), shape ``qd.shape``."""
    xp = namespace(qd)
    return machine.F_v * qd + machine.F_c * _smooth_sign(xp, qd, machine.eps_f)


def task_contact_force(Xd: Any, machine: Biglide) -> Any:
    """Task-space contact force ``C_v Ẋ + C_d (2/π) atan(Ẋ/eps_f)`` (N), shape ``(..., 2)``."""
    xp = namespace(Xd)
    if not machine.has_contact:
        return 0.0 * Xd
    Cv, Cd = constant(xp, machine.C_v, Xd), constant(xp, machine.C_d, Xd)
    return Cv * Xd + Cd * _smooth_sign(xp, Xd, machine.eps_f)


def decoupled_acceleration(Xd: Any, v: Any, machine: Biglide) -> Any:
    """EE acceleration of the decoupled system ``Ẍ = v - C_dec f_c(Ẋ)`` (m/s², eq. 19)."""
    if not machine.has_contact or all(c == 0.0 for c in machine.C_dec):
        return v
    xp = namespace(Xd, v)
    return v - constant(xp, machine.C_dec, Xd) * task_contact_force(Xd, machine)


def solve_transpose_jacobian(xp: Any, x: Any, F: Any, machine: Biglide) -> Any:
    """``J^{-T} F`` for ``J = [[p, 1], [q, 1]]`` in closed form, shape ``(..., 2)``."""
    p, q = slope_terms(x, machine)
    # J^T = [[p, q], [1, 1]];  J^{-T} = 1/(p - q) [[1, -q], [-1, p]]
    det = p - q
    return stack_last(xp, [(F[..., 0] - q * F[..., 1]) / det, (p * F[..., 1] - F[..., 0]) / det])


def _mass_terms(xp: Any, x: Any, machine: Biglide) -> tuple[Any, ...]:
    """What the fused dynamics share: ``pq = (p, q)`` stacked ``(2, ...)``, ``k12 = m_s +
    m_leg / 2``, the entries of ``M`` (``m11, m12, m22``) and of ``M' = dM/dx`` (``d11 / 2``
    and ``d12``), with both legs' slopes and their x-derivatives computed in one pass over the
    stacked leg offsets (half the array operations; each leg's numbers as before, to the bit:
    halving is exact)."""
    m = machine
    a = leg_offsets_stacked(xp, x, machine)
    L2 = m.L**2
    s = xp.sqrt(L2 - a * a)
    pq = -a / s
    dpq = -L2 / (s * s * s)
    p, q = pq[0], pq[1]
    k11, k12 = m.m_s + m.m_leg / 3.0, m.m_s + m.m_leg / 2.0
    pp, pd = pq * pq, pq * dpq
    m11 = m.m_ee + 2.0 * m.m_leg / 3.0 + k11 * (pp[0] + pp[1])
    m12 = k12 * (p + q)
    m22 = m.m_ee + 2.0 * m.m_s + 2.0 * m.m_leg
    half_d11 = k11 * (pd[0] + pd[1])
    d12 = k12 * (dpq[0] + dpq[1])
    return pq, k12, m11, m12, m22, half_d11, d12


def inverse_dynamics(X: Any, Xd: Any, Xdd: Any, machine: Biglide) -> Any:
    """Actuator forces ``tau = J^{-T}(M Ẍ + c + G + f_c) + tau_f(J Ẋ)`` (N), shape ``(..., 2)`` (eq. 6).

    Written out in components, with ``p, q`` and their x-derivatives computed once and the
    two legs' friction in one pass: the solver differentiates this twice, and one move's
    verification is a few dozen such operations, so every operation saved counts. It equals
    the composition of :func:`mass_matrix`, :func:`coriolis`, :func:`gravity`,
    :func:`task_contact_force` and :func:`joint_friction` (checked by the tests). The result
    is a view with the leg axis last (not contiguous).
    """
    xp = namespace(X, Xd, Xdd)
    m = machine
    xd, yd = Xd[..., 0], Xd[..., 1]
    pq, k12, m11, m12, m22, half_d11, d12 = _mass_terms(xp, X[..., 0], machine)
    p, q = pq[0], pq[1]
    # c = ẋ M' Ẋ - ½ [Ẋᵀ M' Ẋ, 0] with M' = [[d11, d12], [d12, 0]]
    Fx = m11 * Xdd[..., 0] + m12 * Xdd[..., 1] + xd * (half_d11 * xd)
    Fy = m12 * Xdd[..., 0] + m22 * Xdd[..., 1] + xd * (d12 * xd)
    if m.g_y != 0.0:
        Fx = Fx - m.g_y * k12 * (p + q)
        Fy = Fy - m.g_y * (m.m_ee + m.m_leg + 2.0 * k12)
    if m.has_contact:
        fc = task_contact_force(Xd, machine)
        Fx, Fy = Fx + fc[..., 0], Fy + fc[..., 1]
    # J^{-T} F per leg: ((Fx - q Fy) / (p - q), (Fx - p Fy) / (q - p)), both legs at once
    qp = flip_first(xp, pq)
    tau = (Fx - qp * Fy) / (pq - qp)
    qd = pq * xd + yd  # joint velocities q̇_i = p_i ẋ + ẏ
    tau = tau + m.F_v * qd + m.F_c * (2.0 / math.pi) * xp.arctan(qd / m.eps_f)
    return first_to_last(xp, tau)


def decoupling_force(X: Any, Xd: Any, v: Any, machine: Biglide) -> Any:
    """Forces of the decoupling law (Theorem 1) for the new control ``v`` (m/s²), shape ``(..., 2)``."""
    return inverse_dynamics(X, Xd, decoupled_acceleration(Xd, v, machine), machine)


def forward_dynamics(X: Any, Xd: Any, tau: Any, machine: Biglide) -> Any:
    """EE acceleration ``Ẍ = M^{-1}(Jᵀ(tau - tau_f) - c - G - f_c)`` (m/s²), shape ``(..., 2)``.

    Written out in components, as :func:`inverse_dynamics` (a plant simulation calls it at every
    integrator stage); it inverts :func:`inverse_dynamics` (checked by the tests).
    """
    xp = namespace(X, Xd, tau)
    m = machine
    xd, yd = Xd[..., 0], Xd[..., 1]
    pq, k12, m11, m12, m22, half_d11, d12 = _mass_terms(xp, X[..., 0], machine)
    p, q = pq[0], pq[1]
    qd1, qd2 = p * xd + yd, q * xd + yd
    sign = 2.0 / math.pi
    t1 = tau[..., 0] - m.F_v * qd1 - m.F_c * sign * xp.arctan(qd1 / m.eps_f)
    t2 = tau[..., 1] - m.F_v * qd2 - m.F_c * sign * xp.arctan(qd2 / m.eps_f)
    # Jᵀ (tau - tau_f) - c, with c = [½ d11 ẋ², d12 ẋ²] (M' = [[d11, d12], [d12, 0]])
    rx = p * t1 + q * t2 - xd * (half_d11 * xd)
    ry = t1 + t2 - xd * (d12 * xd)
    if m.g_y != 0.0:
        rx = rx + m.g_y * k12 * (p + q)
        ry = ry + m.g_y * (m.m_ee + m.m_leg + 2.0 * k12)
    if m.has_contact:
        fc = task_contact_force(Xd, machine)
        rx, ry = rx - fc[..., 0], ry - fc[..., 1]
    det = m11 * m22 - m12 * m12
    return stack_last(xp, [(m22 * rx - m12 * ry) / det, (m11 * ry - m12 * rx) / det])
