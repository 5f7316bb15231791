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
- polynomials: kinetic-energy quadrature, velocity, workspace and passage rows.

Each AL term is ``F(atoms, h)``, and the chain rule gives
``∇²L = Σ (∂F/∂atom) ∇²atom + J_atomᵀ ∇²F J_atom``; the end state's Jacobian ``T`` is the
identity but for seven entries, so ``Tᵀ A T`` is a few row and column operations.

Speed: on tensors this small the number of operations sets the run time, and so does their
layout. The small axes lead (``(K, E, I, b, N)``; the Hessian's upper triangle accumulates
in a ``(7, 7, b, N)`` tensor) so that every operation runs on contiguous ``(b, N)`` blocks;
trailing axes of size 2–4 would defeat vectorization.

The rows of ``g`` and ``s`` are those of :func:`pkmpipe.ocp.transcription.evaluate_periods`,
in its layout.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from pkmpipe.machine.biglide import Biglide
from pkmpipe.ocp.augmented_lagrangian import period_weights
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription

Tensor = torch.Tensor

#: Internal index of each local variable: the forces depend on the first six, so their
#: Hessian is the leading 6×6 block; ``_PERM`` maps to the order of ``u_k``.
IX, IXD, IYD, IAX, IAY, IH, IY = range(7)
_PERM = (IX, IY, IXD, IYD, IAX, IAY, IH)
#: Flat internal index of the stored upper-triangle entry behind each public ``(i, j)``.
_GATHER = torch.tensor([7 * min(i, j) + max(i, j) for i in _PERM for j in _PERM])
_UPPER6 = torch.triu(torch.ones(6, 6, dtype=DTYPE))[..., None, None]


class _Jet:
    """Second-order jet ``(f, f', f'')`` of an elementwise function of the EE abscissa ``x``."""

    __slots__ = ("d0", "d1", "d2")

    def __init__(self, d0: Tensor, d1: Tensor, d2: Tensor) -> None:
        self.d0, self.d1, self.d2 = d0, d1, d2

    def __add__(self, o: _Jet | float) -> _Jet:
        if isinstance(o, _Jet):
            return _Jet(self.d0 + o.d0, self.d1 + o.d1, self.d2 + o.d2)
        return _Jet(self.d0 + o, self.d1, self.d2)

    def __neg__(self) -> _Jet:
        return _Jet(-self.d0, -self.d1, -self.d2)

    def __sub__(self, o: _Jet) -> _Jet:
        return _Jet(self.d0 - o.d0, self.d1 - o.d1, self.d2 - o.d2)

    def __mul__(self, o: _Jet | float) -> _Jet:
        if isinstance(o, _Jet):
            return _Jet(
                self.d0 * o.d0,
                self.d1 * o.d0 + self.d0 * o.d1,
                self.d2 * o.d0 + 2.0 * self.d1 * o.d1 + self.d0 * o.d2,
            )
        return _Jet(self.d0 * o, self.d1 * o, self.d2 * o)

    def __truediv__(self, o: _Jet) -> _Jet:
        r0 = self.d0 / o.d0
        r1 = (self.d1 - r0 * o.d1) / o.d0
        r2 = (self.d2 - 2.0 * r1 * o.d1 - r0 * o.d2) / o.d0
        return _Jet(r0, r1, r2)

    def reciprocal(self) -> _Jet:
        r0 = 1.0 / self.d0
        r1 = -r0 * r0 * self.d1
        return _Jet(r0, r1, -(2.0 * r1 * self.d1 + r0 * self.d2) * r0)

    def sqrt(self) -> _Jet:
        r0 = torch.sqrt(self.d0)
        r1 = 0.5 * self.d1 / r0
        return _Jet(r0, r1, (0.5 * self.d2 - r1 * r1) / r0)

    def abs(self) -> _Jet:
        sign = torch.sign(self.d0)
        return _Jet(self.d0 * sign, self.d1 * sign, self.d2 * sign)

    def unsqueeze(self, dim: int) -> _Jet:
        return _Jet(self.d0.unsqueeze(dim), self.d1.unsqueeze(dim), self.d2.unsqueeze(dim))

    def __getitem__(self, idx: Any) -> _Jet:
        return _Jet(self.d0[idx], self.d1[idx], self.d2[idx])

    @staticmethod
    def const(value: float, like: Tensor) -> _Jet:
        zero = torch.zeros_like(like)
        return _Jet(zero + value, zero, zero)

    @staticmethod
    def stack(jets: list[_Jet], dim: int) -> _Jet:
        return _Jet(
            torch.stack([j.d0 for j in jets], dim),
            torch.stack([j.d1 for j in jets], dim),
            torch.stack([j.d2 for j in jets], dim),
        )


class _Hessian:
    """Gradient ``(7, b, N)`` and upper triangle of the Hessian ``(7, 7, b, N)`` in the internal
    order, accumulated in place: every entry is a contiguous ``(b, N)`` block."""

    def __init__(self, b: int, N: int, like: Tensor) -> None:
        self.G = like.new_zeros(7, b, N)
        self.H = like.new_zeros(7, 7, b, N)

    def grad(self, i: int, val: Tensor | float) -> None:
        self.G[i] += val

    def hess(self, i: int, j: int, val: Tensor | float) -> None:
        self.H[min(i, j), max(i, j)] += val

    def result(self) -> tuple[Tensor, Tensor]:
        """Gradient ``(b, N, 7)`` and symmetric Hessian ``(b, N, 7, 7)`` in the order of ``u_k``."""
        b, N = self.G.shape[1:]
        H = self.H.view(49, b, N)[_GATHER].permute(1, 2, 0).reshape(b, N, 7, 7)
        return self.G[list(_PERM)].permute(1, 2, 0).contiguous(), H


def _slopes(x: Tensor, d: float, L: float) -> tuple[_Jet, _Jet, _Jet, _Jet]:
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
        out.append((_Jet(-a / s, p1, p2), _Jet(p1, p2, p3)))
    (P, Pd), (Q, Qd) = out
    return P, Q, Pd, Qd


def _smooth(s: Tensor, lin: float, dry: float, eps: float) -> tuple[Tensor, Tensor, Tensor]:
    """``lin s + dry (2/π) atan(s/eps)`` and its first two derivatives in ``s``."""
    z = s / eps
    den = 1.0 + z * z
    c = 2.0 / math.pi
    f0 = lin * s + dry * c * torch.atan(z)
    f1 = dry * c / (eps * den) + lin
    f2 = dry * c * (-2.0 * z) / (eps * eps * den * den)
    return f0, f1, f2


def _kappa(P: _Jet, Q: _Jet) -> _Jet:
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


def _active(rho: Tensor, g: Tensor, mu: Tensor) -> tuple[Tensor, Tensor]:
    """``t = max(0, rho + mu g)`` and the indicator of ``t > 0``."""
    t = torch.clamp(rho + mu * g, min=0.0)
    return t, torch.sign(t)  # t >= 0: sign is the 0/1 indicator, without a dtype conversion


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
    acc = _Hessian(b, N, hk)
    value = -(w * rho * rho).sum(-1) * (0.5 / mu)
    # (x, y, ẋ, ẏ, v_x, v_y), each a contiguous (b, N) block: strided views slow every operation
    u6 = torch.cat([Xk, Xdk, vk], -1).permute(2, 0, 1).contiguous()
    h = hk.contiguous()
    val_f, P, Q = _forces(acc, tr, u6, h, rho, w, mu)
    value = value + val_f + _kinetic_and_time(acc, tr, u6, h)
    value = value + _sample_rows(acc, tr, u6, P[0], Q[0], rho, w, mu)
    if tr.n_passages:
        value = value + _passages(acc, tr, Xk, data, rho, sigma, w, mu)
    G, H = acc.result()
    return value, G, H


def _forces(
    acc: _Hessian,
    tr: Transcription,
    u6: Tensor,
    h: Tensor,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
) -> tuple[Tensor, _Jet, _Jet]:
    """Energy quadrature and force rows at both ends of every period; returns their value
    and the jets of ``p, q`` at both ends, ``(E, b, N)``.

    Layout: the small axes lead, ``(K, E, I, b, N)`` (kind of term of ``F``; start/end of the
    period; leg), so that every operation runs on contiguous ``(b, N)`` blocks.
    """
    cfg = tr.config
    m, lim = _biglide(tr), cfg.limits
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

    def const(c: float) -> _Jet:
        return _Jet.const(c, xs)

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
        fx = _smooth(XD, m.C_v[0], m.C_d[0], m.eps_f)
        fy = _smooth(YD, m.C_v[1], m.C_d[1], m.eps_f)
        Fx += [const(1.0), const(0.0)]
        Fy += [const(0.0), const(1.0)]
        phi += [fx[0], fy[0]]
    Fxs, Fys = _Jet.stack(Fx, 0), _Jet.stack(Fy, 0)  # (K, E, b, N)
    # tau = J^{-T} F with J^{-T} = [[1, -q], [-1, p]] / (p - q): coefficients (K, E, I, b, N)
    c = _Jet.stack([Fxs - Q * Fys, P * Fys - Fxs], 2) * (P - Q).reciprocal().unsqueeze(1)
    PHI = torch.stack(phi)  # (K, E, 1, b, N)
    c_ax, c_ay, c_xx = c[0], c[1], c[2]
    r = _Jet.stack([P, Q], 1)  # q̇_i = r_i ẋ + ẏ, (E, I, b, N)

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
    f0, f1, f2 = _smooth(r.d0 * XD + YD, m.F_v, m.F_c, m.eps_f)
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
    tmax = torch.tensor(lim.tau_max, dtype=DTYPE)[:, None, None]  # (I, 1, 1)
    tmin = torch.tensor(lim.tau_min, dtype=DTYPE)[:, None, None]
    if cfg.cost.quadrature == "left":
        ce = torch.stack([tr.weights[0] / tmax**2, torch.zeros_like(tmax)])  # (E, I, 1, 1)
    else:
        ce = (0.5 * tr.weights[0] / tmax**2).expand(2, 2, 1, 1)
    sl = tr.layout().ineq["force"]
    # blocks (start <= max, start >= min, end <= max, end >= min) -> (E, up/lo, I, b, N)
    rho_f = rho[:, sl].reshape(b, 2, 2, N, 2).permute(1, 2, 4, 0, 3).contiguous()
    w_f = w[sl].reshape(2, 2, N, 2).permute(0, 1, 3, 2)[..., None, :].contiguous()
    mu_ = mu[:, None]
    t_up, a_up = _active(rho_f[:, 0], (T - tmax) / tmax, mu_)
    t_lo, a_lo = _active(rho_f[:, 1], (tmin - T) / -tmin, mu_)
    ceT = ce * T
    wt_up, wt_lo = w_f[:, 0] * t_up, w_f[:, 1] * t_lo
    alpha = wt_up / tmax + wt_lo / tmin + 2.0 * h * ceT  # ∂F/∂tau
    beta = mu_ * (w_f[:, 0] * a_up / tmax**2 + w_f[:, 1] * a_lo / tmin**2) + 2.0 * h * ce
    gamma = 2.0 * ceT  # ∂²F/∂tau∂h
    value = (h * (ceT * T).sum((0, 1))).sum(-1)
    value = value + (wt_up * t_up + wt_lo * t_lo).sum((0, 1, 3)) * (0.5 / mu)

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
    acc.G[IH] += (ceT * T).sum((0, 1))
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
    return value, P, Q


def _kinetic_and_time(acc: _Hessian, tr: Transcription, u6: Tensor, h: Tensor) -> Tensor:
    """Kinetic-energy quadrature and travel-time cost; returns their value."""
    cfg = tr.config
    cv = tr.weights[1] / cfg.limits.v_max**2
    value = tr.weights[2] * h.sum(-1)
    acc.grad(IH, tr.weights[2])
    h2 = h * h
    for iv, ia, V, a in ((IXD, IAX, u6[2], u6[4]), (IYD, IAY, u6[3], u6[5])):
        if cfg.cost.quadrature == "left":
            cvh = cv * h
            value = value + (cvh * V * V).sum(-1)
            acc.grad(iv, 2.0 * cvh * V)
            acc.grad(IH, cv * V * V)
            acc.hess(iv, iv, 2.0 * cvh)
            acc.hess(iv, IH, 2.0 * cv * V)
        else:
            # ∫_0^h (V + t a)² dt = h V² + h² V a + h³ a² / 3
            Vha = V + h * a
            value = value + cv * (h * V * V + h2 * V * a + h2 * h * a * a / 3.0).sum(-1)
            acc.grad(iv, cv * (2.0 * h * V + h2 * a))
            acc.grad(ia, cv * h2 * (V + 2.0 * h * a / 3.0))
            acc.grad(IH, cv * Vha * Vha)
            acc.hess(iv, iv, 2.0 * cv * h)
            acc.hess(iv, ia, cv * h2)
            acc.hess(ia, ia, 2.0 * cv * h2 * h / 3.0)
            acc.hess(iv, IH, 2.0 * cv * Vha)
            acc.hess(ia, IH, 2.0 * cv * h * Vha)
            acc.hess(IH, IH, 2.0 * cv * a * Vha)
    return value


def _sample_rows(
    acc: _Hessian,
    tr: Transcription,
    u6: Tensor,
    P: _Jet,
    Q: _Jet,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
) -> Tensor:
    """Velocity, workspace and conditioning rows at samples ``1 … N-1``, each the start of its
    period (``P, Q``: jets of ``p, q`` there, ``(b, N)``); returns their value.

    Period 0 has no such rows: its multipliers and weights are padded with zeros, so every
    operation runs on whole ``(b, N)`` blocks.
    """
    cfg = tr.config
    lim, ws = cfg.limits, cfg.workspace
    layout = tr.layout()
    b, N = u6.shape[1:]
    mu2 = mu[:, None]
    inv2mu = 0.5 / mu

    def pad(t: Tensor) -> Tensor:
        """``(..., N-1)`` -> ``(..., N)`` with a zero for period 0."""
        return torch.cat([t.new_zeros(*t.shape[:-1], 1), t], -1)

    # boxes on u = (x, y, ẋ, ẏ), layout (up/lo, u, b, N): rows (u - hi)/s, (lo - u)/s <= 0
    sl_v, sl_w = layout.ineq["velocity"], layout.ineq["workspace"]
    r_box = pad(
        torch.cat(
            [
                rho[:, sl_w].reshape(b, 2, 2, N - 1).permute(2, 1, 0, 3),  # (b, axis, up/lo, k)
                rho[:, sl_v].reshape(b, 2, N - 1, 2).permute(1, 3, 0, 2),  # (b, up/lo, k, axis)
            ],
            1,
        )
    )
    w_box = pad(
        torch.cat(
            [
                w[sl_w].reshape(2, 2, N - 1).transpose(0, 1),
                w[sl_v].reshape(2, N - 1, 2).transpose(1, 2),
            ],
            1,
        )
    )[:, :, None]  # (up/lo, u, 1, N)
    vm = lim.v_max
    lo = torch.tensor([ws.x_min, ws.y_min, -vm, -vm], dtype=DTYPE)[:, None, None]
    hi = torch.tensor([ws.x_max, ws.y_max, vm, vm], dtype=DTYPE)[:, None, None]
    scale = torch.tensor(
        [0.5 * (ws.x_max - ws.x_min), 0.5 * (ws.y_max - ws.y_min), vm, vm], dtype=DTYPE
    )[:, None, None]
    U = u6[:4]  # (u, b, N)
    t1, a1 = _active(r_box[0], (U - hi) / scale, mu2)
    t2, a2 = _active(r_box[1], (lo - U) / scale, mu2)
    w1t, w2t = w_box[0] * t1, w_box[1] * t2
    value = (w1t * t1 + w2t * t2).sum((0, 2)) * inv2mu
    idx = torch.tensor([IX, IY, IXD, IYD])
    acc.G.index_add_(0, idx, (w1t - w2t) / scale)
    acc.H.view(49, b, N).index_add_(0, idx * 8, mu2 * (w_box[0] * a1 + w_box[1] * a2) / scale**2)

    kap = _kappa(P, Q)
    sl = layout.ineq["conditioning"]
    rho_k, w_k = pad(rho[:, sl].reshape(b, 2, N - 1)), pad(w[sl].reshape(2, N - 1))
    s_hi, s_lo = lim.kappa_max, max(lim.kappa_min, 1.0)  # rows kappa <= max, kappa >= min
    t1, a1 = _active(rho_k[:, 0], (kap.d0 - lim.kappa_max) / s_hi, mu2)
    t2, a2 = _active(rho_k[:, 1], (lim.kappa_min - kap.d0) / s_lo, mu2)
    w1t, w2t = w_k[0] * t1, w_k[1] * t2
    value = value + (w1t * t1 + w2t * t2).sum(-1) * inv2mu
    dk = w1t / s_hi - w2t / s_lo  # ∂F/∂kappa
    ddk = mu2 * (w_k[0] * a1 / s_hi**2 + w_k[1] * a2 / s_lo**2)  # ∂²F/∂kappa²
    acc.grad(IX, dk * kap.d1)
    acc.hess(IX, IX, ddk * kap.d1 * kap.d1 + dk * kap.d2)
    return value


def _passages(
    acc: _Hessian,
    tr: Transcription,
    Xk: Tensor,
    data: BatchData,
    rho: Tensor,
    sigma: Tensor,
    w: Tensor,
    mu: Tensor,
) -> Tensor:
    """Passage rows at their samples ``k_l`` (the start of period ``k_l``); returns their value."""
    b, N = Xk.shape[:2]
    idx = list(tr.passage_indices)
    diff = Xk[:, idx] - data.passages  # (b, P, 2)
    mu2 = mu[:, None]

    def scatter(vals: Tensor) -> Tensor:
        out = Xk.new_zeros(b, N)
        out[:, idx] = vals
        return out

    if tr.exact_passages:
        sg = sigma.reshape(b, -1, 2)
        value = (sg * diff + 0.5 * mu[:, None, None] * diff * diff).sum((1, 2))
        gp = sg + mu[:, None, None] * diff
        acc.grad(IX, scatter(gp[..., 0]))
        acc.grad(IY, scatter(gp[..., 1]))
        mu_at = scatter(mu2.expand(b, len(idx)))
        acc.hess(IX, IX, mu_at)
        acc.hess(IY, IY, mu_at)
        return value
    # (|d|² - tol²) / (2 tol) <= 0: gradient d / tol, Hessian I / tol
    tol = tr.config.limits.tol_pass
    sl = tr.layout().ineq["passage"]
    rho_p, w_p = rho[:, sl], w[sl]
    tp, ap = _active(rho_p, ((diff * diff).sum(-1) - tol * tol) / (2.0 * tol), mu2)
    wt = w_p * tp
    value = (wt * tp).sum(-1) * (0.5 / mu)
    dx, dy = (diff / tol).unbind(-1)
    acc.grad(IX, scatter(wt * dx))
    acc.grad(IY, scatter(wt * dy))
    c2 = w_p * ap * mu2
    diag = wt / tol
    acc.hess(IX, IX, scatter(c2 * dx * dx + diag))
    acc.hess(IX, IY, scatter(c2 * dx * dy))
    acc.hess(IY, IY, scatter(c2 * dy * dy + diag))
    return value
