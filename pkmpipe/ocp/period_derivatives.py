"""Closed-form value, gradient and Hessian of the per-period augmented-Lagrangian terms: the
biglide's fast path (:meth:`pkmpipe.machine.biglide.Biglide.period_derivatives`; any other
machine gets the same from :mod:`pkmpipe.ocp.period_autodiff`, by automatic differentiation).

The ALD solver's Newton loop needs, for every period ``k``, the derivatives of the AL terms
that depend on that period's local variables ``u_k = (x_k, y_k, ẋ_k, ẏ_k, v_xk, v_yk, h_k)``
only (everything but the travel time, which the solver adds analytically). This module writes
them out with plain tensor operations, no autodiff. Every non-linearity is a function of a few
atoms per period:

- the forces ``tau(x, ẋ, ẏ, a_x, a_y)`` at the start ``(X_k, Ẋ_k)`` and at the end
  ``(X_{k+1}, Ẋ_{k+1}) = step_exact(X_k, Ẋ_k, v_k, h_k)`` of the period, both with ``Ẍ = v_k``.
  Each component is ``Σ_j c_j(x) phi_j(ẋ, ẏ, a) + tau_f(r(x) ẋ + ẏ)``: ``tau = J^{-T} F``
  with ``F`` linear in ``phi = (a_x, a_y, ẋ², 1, f_cx(ẋ), f_cy(ẏ))`` and coefficients that depend
  on ``x`` alone (through ``p, q, p', q'``), carried as second-order 1-D jets ``(c, c', c'')``;
- the condition number ``kappa(x)``, a 1-D jet as well;
- polynomials: kinetic-energy quadrature, velocity, workspace and passage rows, and the
  outer functions of the force and conditioning rows, as on every machine
  (:mod:`pkmpipe.ocp.period_terms`).

Each AL term is ``F(atoms, h)``, and the chain rule gives
``∇²L = Σ (∂F/∂atom) ∇²atom + J_atomᵀ ∇²F J_atom``; the end state's Jacobian ``T`` is the
identity but for seven entries, so ``Tᵀ A T`` is a few row and column operations.

Speed: on tensors this small the number of operations sets the run time, and so does their
layout. The small axes lead (``(K, E, I, b, N)``; the Hessian's upper triangle accumulates
in a ``(7, 7, b, N)`` :class:`~pkmpipe.ocp.period_terms.PeriodBlock`) so that every operation
runs on contiguous ``(b, N)`` blocks; trailing axes of size 2–4 would defeat vectorization.

The rows of ``g`` and ``s`` are those of :func:`pkmpipe.ocp.transcription.evaluate_periods`,
in its layout.
"""

from __future__ import annotations

import torch

from pkmpipe.machine.biglide import Biglide
from pkmpipe.machine.jets import Jet, friction_jet
from pkmpipe.ocp import period_terms as terms
from pkmpipe.ocp.augmented_lagrangian import period_weights
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription

Tensor = torch.Tensor

#: Internal index of each local variable: the forces depend on the first six, so their
#: Hessian is the leading 6×6 block (the block keeps its upper triangle).
IX, IXD, IYD, IAX, IAY, IH, IY = range(7)
SLOTS = terms.Slots(X=(IX, IY), Xd=(IXD, IYD), v=(IAX, IAY), h=IH)
_UPPER6 = torch.triu(torch.ones(6, 6, dtype=DTYPE))[..., None, None]


def _slopes(x: Tensor, d: float, L: float) -> tuple[Jet, Jet, Jet, Jet]:
    """Jets of ``p, q`` and of ``p' = dp/dx, q'`` (``p = -a1/s1``, ``p' = -L²/s1³``, ...)."""
    L2 = L * L
    out = []
    for a in (x - d, x + d):
        s2 = L2 - a * a
        s = torch.sqrt(s2)
        s3 = s2 * s
        s5 = s3 * s2
        p1 = -L2 / s3
        p2 = -3.0 * L2 * a / s5
        p3 = -3.0 * L2 * (s2 + 5.0 * a * a) / (s5 * s2)
        out.append((Jet(-a / s, p1, p2), Jet(p1, p2, p3)))
    (P, Pd), (Q, Qd) = out
    return P, Q, Pd, Qd


def _kappa(P: Jet, Q: Jet) -> Jet:
    """Jet of the condition number ``(A + √B) / (2 |p - q|)`` (SPEC App. A)."""
    s = P * P + Q * Q
    A = s + 2.0
    sqrtB = (s * s + (P * Q) * 8.0 + 4.0).sqrt()
    return (A + sqrtB) / ((P - Q).abs() * 2.0)


def _biglide(tr: Transcription) -> Biglide:
    """The batch's machine: these closed forms are the biglide's (SPEC §1–2)."""
    m = tr.config.machine
    if not isinstance(m, Biglide):
        raise TypeError(
            f"closed-form period derivatives are the biglide's; machine.kind = {m.kind}: use "
            "pkmpipe.ocp.period_autodiff"
        )
    return m


def period_al_derivatives(
    tr: Transcription,
    Xk: Tensor,
    Xdk: Tensor,
    vk: Tensor,
    hk: Tensor,
    data: BatchData,
    rho: Tensor,
    sigma: Tensor,
    mu: Tensor,
    weights: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """Per-row value ``(b,)``, gradient ``(b, N, 7)`` and Hessian ``(b, N, 7, 7)`` of the AL terms.

    The value is ``cost + sigmaᵀ s + mu/2 |s|² + Σ_i w_i (max(0, rho_i + mu g_i)² - rho_i²) / (2 mu)``
    of ``evaluate_periods(tr, Xk, Xdk, X1, Xd1, hk, vk, data)`` with
    ``(X1, Xd1) = step_exact(Xk, Xdk, vk, hk)``; derivatives are taken in the local variables
    ``u_k = (x_k, y_k, ẋ_k, ẏ_k, v_xk, v_yk, h_k)`` of every period (the Hessian in ``u`` is
    block-diagonal by period: block ``k`` is ``[:, k]``). No autodiff: run it under
    ``torch.no_grad()`` or not, it builds no graph worth keeping.

    Parameters
    ----------
    tr : Transcription
        Structure of the batch. Task contact with a non-zero ``C_dec`` is not covered (the
        dynamics then leave the exact step): :class:`NotImplementedError`.
    Xk, Xdk, vk : Tensor, (b, N, 2)
        States at the start of every period (m, m/s) and accelerations (m/s²).
    hk : Tensor, (b, N)
        Periods (s).
    data : BatchData
        Passage points (m) of the batch (only ``data.passages`` is read).
    rho : Tensor, (b, m_ineq)
        Inequality multipliers (``>= 0``).
    sigma : Tensor, (b, m_eq)
        Equality multipliers (exact passages).
    mu : Tensor, (b,)
        Penalties (``> 0``).
    weights : Tensor, (m_ineq,)
        Weights of the inequality rows (a 0/1 mask). The travel-time row couples all
        periods, so its weight must be zero (:class:`ValueError` otherwise).

    Returns
    -------
    value : Tensor, (b,)
    grad : Tensor, (b, N, 7)
    hess : Tensor, (b, N, 7, 7), symmetric
    """
    m = _biglide(tr)
    if m.decoupled_contact:
        raise NotImplementedError(
            f"closed-form period derivatives need C_dec f_c = 0; machine.C_dec = {m.C_dec} "
            f"with contact C_v = {m.C_v}, C_d = {m.C_d}"
        )
    w = period_weights(tr, weights)
    b, N = hk.shape
    acc = terms.PeriodBlock(SLOTS, b, N, hk, upper=True)
    value = -(w * rho * rho).sum(-1) * (0.5 / mu)
    # (x, y, ẋ, ẏ, v_x, v_y), each a contiguous (b, N) block: strided views slow every operation
    u6 = torch.cat([Xk, Xdk, vk], -1).permute(2, 0, 1).contiguous()
    h = hk.contiguous()
    val_f, P, Q = _forces(acc, tr, u6, h, rho, w, mu)
    value = value + val_f + terms.kinetic_and_time(acc, tr, u6, h)
    value = value + _sample_rows(acc, tr, u6, P[0], Q[0], rho, w, mu)
    if tr.n_passages:
        value = value + terms.passages(acc, tr, Xk, data, rho, sigma, w, mu)
    G, H = acc.result()
    return value, G, H


def _forces(
    acc: terms.PeriodBlock,
    tr: Transcription,
    u6: Tensor,
    h: Tensor,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
) -> tuple[Tensor, Jet, Jet]:
    """Energy quadrature and force rows at both ends of every period; returns their value
    and the jets of ``p, q`` at both ends, ``(E, b, N)``.

    Layout: the small axes lead, ``(K, E, I, b, N)`` (kind of term of ``F``; start/end of the
    period; leg), so that every operation runs on contiguous ``(b, N)`` blocks.
    """
    m = _biglide(tr)
    b, N = h.shape
    x, _, xd, yd, ax, ay = u6
    # end state by step_exact: x1 = x + h ẋ + ½ h² a_x, ẋ1 = ẋ + h a_x, ẏ1 = ẏ + h a_y
    xs = torch.stack([x, x + h * xd + 0.5 * h * h * ax])  # (E, b, N)
    XD = torch.stack([xd, xd + h * ax])[:, None]  # (E, 1, b, N)
    YD = torch.stack([yd, yd + h * ay])[:, None]
    P, Q, Pd, Qd = _slopes(xs, m.R - m.r, m.L)
    k11, k12 = m.m_s + m.m_leg / 3.0, m.m_s + m.m_leg / 2.0
    m22 = m.m_ee + 2.0 * m.m_s + 2.0 * m.m_leg
    m11 = (P * P + Q * Q) * k11 + (m.m_ee + 2.0 * m.m_leg / 3.0)
    m12 = (P + Q) * k12
    half_d11 = (P * Pd + Q * Qd) * k11
    d12 = (Pd + Qd) * k12

    def const(c: float) -> Jet:
        return Jet.const(c, xs)

    AX = ax.expand_as(XD)
    AY = ay.expand_as(XD)
    # F = Σ_K (Fx_K, Fy_K) phi_K: M a + (½ d11 ẋ², d12 ẋ²) + G + f_c
    Fx, Fy, phi = [m11, m12, half_d11], [m12, const(m22), d12], [AX, AY, XD * XD]
    fx = fy = None
    if m.g_y != 0.0:
        # G = -g_y (k12 (p + q), m_ee + m_leg + 2 k12)
        Fx.append(m12 * -m.g_y)
        Fy.append(const(-m.g_y * (m.m_ee + m.m_leg + 2.0 * k12)))
        phi.append(torch.ones_like(XD))
    if m.has_contact:
        fx = friction_jet(XD, m.C_v[0], m.C_d[0], m.eps_f)
        fy = friction_jet(YD, m.C_v[1], m.C_d[1], m.eps_f)
        Fx += [const(1.0), const(0.0)]
        Fy += [const(0.0), const(1.0)]
        phi += [fx[0], fy[0]]
    Fxs, Fys = Jet.stack(Fx, 0), Jet.stack(Fy, 0)  # (K, E, b, N)
    # tau = J^{-T} F with J^{-T} = [[1, -q], [-1, p]] / (p - q): coefficients (K, E, I, b, N)
    c = Jet.stack([Fxs - Q * Fys, P * Fys - Fxs], 2) * (P - Q).reciprocal().unsqueeze(1)
    PHI = torch.stack(phi)  # (K, E, 1, b, N)
    c_ax, c_ay, c_xx = c[0], c[1], c[2]
    r = Jet.stack([P, Q], 1)  # q̇_i = r_i ẋ + ẏ, (E, I, b, N)

    # derivatives of tau in w = (x, ẋ, ẏ, a_x, a_y), each (E, I, b, N)
    T = (c.d0 * PHI).sum(0)
    Tx = (c.d1 * PHI).sum(0)
    Txx = (c.d2 * PHI).sum(0)
    Txd = 2.0 * c_xx.d0 * XD
    Tx_xd = 2.0 * c_xx.d1 * XD
    Txd_xd = 2.0 * c_xx.d0
    Tyd = Tx_yd = Tyd_yd = None
    if fx is not None and fy is not None:
        c_fx, c_fy = c[-2], c[-1]
        Txd = Txd + c_fx.d0 * fx[1]
        Tx_xd = Tx_xd + c_fx.d1 * fx[1]
        Txd_xd = Txd_xd + c_fx.d0 * fx[2]
        Tyd = c_fy.d0 * fy[1]
        Tx_yd = c_fy.d1 * fy[1]
        Tyd_yd = c_fy.d0 * fy[2]
    # joint friction tau_f(r ẋ + ẏ)
    f0, f1, f2 = friction_jet(r.d0 * XD + YD, m.F_v, m.F_c, m.eps_f)
    rx = r.d1 * XD  # ∂q̇/∂x
    f2rx = f2 * rx
    T = T + f0
    Tx = Tx + f1 * rx
    Txx = Txx + f2rx * rx + f1 * r.d2 * XD
    Txd = Txd + f1 * r.d0
    Tx_xd = Tx_xd + f2rx * r.d0 + f1 * r.d1
    Txd_xd = Txd_xd + f2 * r.d0 * r.d0
    Txd_yd = f2 * r.d0
    Tyd = f1 if Tyd is None else Tyd + f1
    Tx_yd = f2rx if Tx_yd is None else Tx_yd + f2rx
    Tyd_yd = f2 if Tyd_yd is None else Tyd_yd + f2
    Tax, Tay = c_ax.d0, c_ay.d0

    # outer function of (tau, h): energy quadrature and force rows
    ft = terms.force_terms(tr, T, h, rho, w, mu)
    alpha, beta, gamma = ft.alpha, ft.beta, ft.gamma  # ∂F/∂tau, ∂²F/∂tau², ∂²F/∂tau∂h

    # gradients of tau in u, (6, E·I, b, N): end state by the chain rule through step_exact,
    # x1 = x + h ẋ + ½ h² a_x, ẋ1 = ẋ + h a_x, ẏ1 = ẏ + h a_y
    zero = torch.zeros_like(h)
    cE = torch.stack([zero, h])[:, None]  # ∂ẋ1/∂a_x = ∂x1/∂ẋ = h at the end, 0 at start
    h2E = 0.5 * cE * cE
    xhE = torch.stack([zero, xd + h * ax])[:, None]  # ∂x1/∂h
    axE = torch.stack([zero, ax])[:, None]
    ayE = torch.stack([zero, ay])[:, None]
    GU = torch.stack(
        [
            Tx,
            Txd + cE * Tx,
            Tyd,
            Tax + h2E * Tx + cE * Txd,
            Tay + cE * Tyd,
            xhE * Tx + axE * Txd + ayE * Tyd,
        ]
    ).reshape(6, 4, b, N)
    # rows of GU: u = (x, ẋ, ẏ, a_x, a_y, h), the internal indices 0 … 5
    acc.G[:6] += (GU * alpha.reshape(4, b, N)).sum(1)
    gam = (GU * gamma.reshape(4, b, N)).sum(1)
    acc.H[:6, IH] += gam
    acc.H[IH, IH] += gam[IH]
    acc.G[IH] += ft.dh
    # Σ β ∇tau ∇tauᵀ over both ends and legs, upper triangle row by row
    GUb = GU * beta.reshape(4, b, N)
    for a in range(6):
        acc.H[a, a:6] += (GUb[a] * GU[a:]).sum(1)

    # Σ α ∇²_w tau per end, then Tᵀ A T (T = identity at the start)
    second = torch.stack(
        [Txx, Tx_xd, Tx_yd, c_ax.d1.expand_as(T), c_ay.d1.expand_as(T), Txd_xd, Txd_yd, Tyd_yd]
    )
    A = (alpha * second).sum(2)  # (8, E, b, N)
    # entries xx, xẋ, xẏ, xa_x, xa_y, ẋẋ, ẋẏ, ẏẏ of A, internal indices
    acc.H[IX, IX : IAY + 1] += A[0:5, 0]
    acc.H[IXD, IXD : IYD + 1] += A[5:7, 0]
    acc.H[IYD, IYD] += A[7, 0]
    M = torch.zeros_like(acc.H[:6, :6])
    M[IX, IX : IAY + 1] = A[0:5, 1]
    M[IXD : IAY + 1, IX] = A[1:5, 1]
    M[IXD, IXD : IYD + 1] = A[5:7, 1]
    M[IYD, IXD] = A[6, 1]
    M[IYD, IYD] = A[7, 1]
    # T = ∂(x1, ẋ1, ẏ1, a_x, a_y, h)/∂u is the identity but for these entries (source row
    # i, target column j): ∂x1/∂(ẋ, a_x, h) = (h, h²/2, ẋ + h a_x), ∂ẋ1/∂(a_x, h) = (h, a_x),
    # ∂ẏ1/∂(a_y, h) = (h, a_y). Tᵀ M T by column then row operations, each target updated
    # from sources not yet changed (ẋ, both source and target, last).
    h2 = 0.5 * h * h
    steps = (
        (IAX, ((IX, h2), (IXD, h))),
        (IH, ((IX, xd + h * ax), (IXD, ax), (IYD, ay))),
        (IAY, ((IYD, h),)),
        (IXD, ((IX, h),)),
    )
    for j, srcs in steps:
        for i, cf in srcs:
            M[:, j] += cf * M[:, i]
    for j, srcs in steps:
        for i, cf in srcs:
            M[j] += cf * M[i]
    acc.H[:6, :6] += M * _UPPER6
    # curvature of the end state: ∂²x1/∂ẋ∂h = 1, ∂²x1/∂a_x∂h = h, ∂²x1/∂h² = a_x,
    # ∂²ẋ1/∂a_x∂h = 1, ∂²ẏ1/∂a_y∂h = 1; weighted by Σ α ∂tau/∂(x1, ẋ1, ẏ1)
    gx1, gxd1, gyd1 = ((alpha[1] * torch.stack([Tx[1], Txd[1], Tyd[1]])).sum(1)).unbind(0)
    acc.hess(IXD, IH, gx1)
    acc.hess(IAX, IH, gx1 * h + gxd1)
    acc.hess(IH, IH, gx1 * ax)
    acc.hess(IAY, IH, gyd1)
    return ft.value, P, Q


def _sample_rows(
    acc: terms.PeriodBlock,
    tr: Transcription,
    u6: Tensor,
    P: Jet,
    Q: Jet,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
) -> Tensor:
    """Workspace, velocity (:func:`~pkmpipe.ocp.period_terms.box_rows`) and conditioning rows
    at samples ``1 … N-1``, each the start of its period (``P, Q``: jets of ``p, q`` there,
    ``(b, N)``); returns their value."""
    value = terms.box_rows(acc, tr, u6, rho, w, mu)
    kap = _kappa(P, Q)
    val_k, dk, ddk = terms.conditioning_terms(tr, kap.d0, rho, w, mu)
    acc.grad(IX, dk * kap.d1)
    acc.hess(IX, IX, ddk * kap.d1 * kap.d1 + dk * kap.d2)
    return value + val_k
