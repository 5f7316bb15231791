"""Closed-form value, gradient and Hessian of the per-period augmented-Lagrangian terms.

The ALD solver's Newton loop needs, for every period ``k``, the derivatives of the AL terms
that depend on that period's local variables ``u_k = (x_k, y_k, ẋ_k, ẏ_k, v_xk, v_yk, h_k)``
only (everything but the travel time, which the solver adds analytically). This module writes
them out with plain tensor operations, no autodiff: every non-linearity is a function of a few
atoms per period,

- the forces ``tau(x, ẋ, ẏ, a_x, a_y)`` at the start ``(X_k, Ẋ_k)`` and at the end
  ``(X_{k+1}, Ẋ_{k+1}) = step_exact(X_k, Ẋ_k, v_k, h_k)`` of the period, both with ``Ẍ = v_k``;
  each component is ``Σ_j c_j(x) phi_j(ẋ, ẏ, a) + tau_f(r(x) ẋ + ẏ)`` with coefficients
  ``c_j`` that are functions of ``x`` alone (through ``p, q`` and ``p', q'``), carried as
  second-order 1-D jets ``(c, c', c'')``;
- the condition number ``kappa(x)``, a 1-D jet as well;
- polynomials: kinetic-energy quadrature, velocity, workspace and passage rows.

Each AL term is then ``F(atoms, h)`` and the chain rule gives
``∇²L = Σ (∂F/∂atom) ∇²atom + J_atomᵀ ∇²F J_atom``. The rows of ``g`` and ``s`` are those of
:func:`pkmpipe.ocp.transcription.evaluate_periods`, in its layout.
"""

from __future__ import annotations

import math

import torch

from pkmpipe.ocp.integrators import step_exact
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription

Tensor = torch.Tensor

#: Index of each local variable in ``u_k``.
IX, IY, IXD, IYD, IAX, IAY, IH = range(7)


class _Jet:
    """Second-order jet ``(f, f', f'')`` of an elementwise function of the EE abscissa ``x``."""

    __slots__ = ("d0", "d1", "d2")

    def __init__(self, d0: Tensor, d1: Tensor, d2: Tensor) -> None:
        self.d0, self.d1, self.d2 = d0, d1, d2

    def __add__(self, o: _Jet | float) -> _Jet:
        if isinstance(o, _Jet):
            return _Jet(self.d0 + o.d0, self.d1 + o.d1, self.d2 + o.d2)
        return _Jet(self.d0 + o, self.d1, self.d2)

    __radd__ = __add__

    def __neg__(self) -> _Jet:
        return _Jet(-self.d0, -self.d1, -self.d2)

    def __sub__(self, o: _Jet | float) -> _Jet:
        return self + (-o)

    def __rsub__(self, o: float) -> _Jet:
        return (-self) + o

    def __mul__(self, o: _Jet | float) -> _Jet:
        if isinstance(o, _Jet):
            return _Jet(
                self.d0 * o.d0,
                self.d1 * o.d0 + self.d0 * o.d1,
                self.d2 * o.d0 + 2.0 * self.d1 * o.d1 + self.d0 * o.d2,
            )
        return _Jet(self.d0 * o, self.d1 * o, self.d2 * o)

    __rmul__ = __mul__

    def __truediv__(self, o: _Jet) -> _Jet:
        r0 = self.d0 / o.d0
        r1 = (self.d1 - r0 * o.d1) / o.d0
        r2 = (self.d2 - 2.0 * r1 * o.d1 - r0 * o.d2) / o.d0
        return _Jet(r0, r1, r2)

    def sqrt(self) -> _Jet:
        r0 = torch.sqrt(self.d0)
        r1 = 0.5 * self.d1 / r0
        r2 = (0.5 * self.d2 - r1 * r1) / r0
        return _Jet(r0, r1, r2)

    def abs(self) -> _Jet:
        sign = torch.sign(self.d0)
        return _Jet(self.d0 * sign, self.d1 * sign, self.d2 * sign)


def _stack(jets: list[_Jet]) -> _Jet:
    """Jets stacked along a new last axis."""
    return _Jet(*(torch.stack([getattr(j, d) for j in jets], -1) for d in ("d0", "d1", "d2")))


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
    sqrtB = (s * s + 8.0 * (P * Q) + 4.0).sqrt()
    return (A + sqrtB) / (2.0 * (P - Q).abs())


def _sym(H: Tensor, i: int, j: int, val: Tensor) -> None:
    """Add ``val`` at ``(i, j)`` and ``(j, i)`` of the last two axes of ``H`` (once if ``i == j``)."""
    H[..., i, j] += val
    if i != j:
        H[..., j, i] += val


def _active(rho: Tensor, g: Tensor, mu: Tensor) -> tuple[Tensor, Tensor]:
    """``t = max(0, rho + mu g)`` and the indicator of ``t > 0``."""
    t = torch.clamp(rho + mu * g, min=0.0)
    return t, (t > 0).to(DTYPE)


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
    block-diagonal by period: block ``k`` is ``[:, k]``).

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
        Mask of the inequality rows. The travel-time row couples all periods, so its weight
        must be zero (:class:`ValueError` otherwise).

    Returns
    -------
    value : Tensor, (b,)
    grad : Tensor, (b, N, 7)
    hess : Tensor, (b, N, 7, 7), symmetric
    """
    cfg = tr.config
    m, lim, ws = cfg.machine, cfg.limits, cfg.workspace
    if m.has_contact and any(c != 0.0 for c in m.C_dec):
        raise NotImplementedError(
            f"closed-form period derivatives need C_dec f_c = 0; machine.C_dec = {m.C_dec} "
            f"with contact C_v = {m.C_v}, C_d = {m.C_d}"
        )
    layout = tr.layout()
    time_col = layout.ineq["travel_time"].start
    w = weights.to(DTYPE)
    if float(w[time_col]) != 0.0:
        raise ValueError(
            f"weights[{time_col}] = {float(w[time_col])}: the travel-time row must be masked "
            "out (it couples all periods)"
        )
    b, N = hk.shape
    h = hk
    x, y = Xk[..., 0], Xk[..., 1]
    xd, yd = Xdk[..., 0], Xdk[..., 1]
    ax, ay = vk[..., 0], vk[..., 1]
    X1, Xd1 = step_exact(Xk, Xdk, vk, hk)
    mu2 = mu[:, None]  # (b, 1)
    inv2mu = 0.5 / mu
    wrho = w * rho
    value = -(wrho * rho).sum(-1) * inv2mu
    G = Xk.new_zeros(b, N, 7)
    H = Xk.new_zeros(b, N, 7, 7)

    def rows(kind: str, shape: tuple[int, ...]) -> tuple[Tensor, Tensor]:
        sl = layout.ineq[kind]
        return rho[:, sl].reshape(b, *shape), w[sl].reshape(*shape)

    # --- forces at both ends of the period: axis E (start, end), then axis I (leg 1, 2) ----------
    xs = torch.stack([x, X1[..., 0]], -1)  # (b, N, E)
    xds = torch.stack([xd, Xd1[..., 0]], -1)
    yds = torch.stack([yd, Xd1[..., 1]], -1)
    P, Q, Pd, Qd = _slopes(xs, m.R - m.r, m.L)
    k11, k12 = m.m_s + m.m_leg / 3.0, m.m_s + m.m_leg / 2.0
    m22 = m.m_ee + 2.0 * m.m_s + 2.0 * m.m_leg
    m11 = (P * P + Q * Q) * k11 + (m.m_ee + 2.0 * m.m_leg / 3.0)
    m12 = (P + Q) * k12
    half_d11 = (P * Pd + Q * Qd) * k11
    d12 = (Pd + Qd) * k12
    inv = _Jet(torch.ones_like(xs), torch.zeros_like(xs), torch.zeros_like(xs)) / (P - Q)
    # tau = J^{-T} F + tau_f, J^{-T} = [[1, -q], [-1, p]] / (p - q), per coefficient of
    # F = (m11 a_x + m12 a_y + ½ d11 ẋ² + G_x + f_cx,  m12 a_x + m22 a_y + d12 ẋ² + G_y + f_cy)
    c_ax = _stack([(m11 - Q * m12) * inv, (P * m12 - m11) * inv])  # (b, N, E, I)
    c_ay = _stack([(m12 - Q * m22) * inv, (P * m22 - m12) * inv])
    c_xx = _stack([(half_d11 - Q * d12) * inv, (P * d12 - half_d11) * inv])
    c_fx = _stack([inv, -inv])
    c_fy = _stack([-(Q * inv), P * inv])
    r = _stack([P, Q])  # q̇_i = r_i ẋ + ẏ

    AX, AY = ax[..., None, None], ay[..., None, None]
    XD, YD = xds[..., None], yds[..., None]
    XD2 = XD * XD
    # value and derivatives in w = (x, ẋ, ẏ, a_x, a_y) of both components at both ends
    T = c_ax.d0 * AX + c_ay.d0 * AY + c_xx.d0 * XD2
    Tx = c_ax.d1 * AX + c_ay.d1 * AY + c_xx.d1 * XD2
    Txx = c_ax.d2 * AX + c_ay.d2 * AY + c_xx.d2 * XD2
    Txd = 2.0 * c_xx.d0 * XD
    Tyd = torch.zeros_like(T)
    Tx_xd = 2.0 * c_xx.d1 * XD
    Tx_yd = torch.zeros_like(T)
    Txd_xd = 2.0 * c_xx.d0
    Txd_yd = torch.zeros_like(T)
    Tyd_yd = torch.zeros_like(T)
    if m.g_y != 0.0:
        Gx = (P + Q) * (-m.g_y * k12)
        Gy = -m.g_y * (m.m_ee + m.m_leg + 2.0 * k12)
        c_0 = _stack([(Gx - Q * Gy) * inv, (P * Gy - Gx) * inv])
        T, Tx, Txx = T + c_0.d0, Tx + c_0.d1, Txx + c_0.d2
    if m.has_contact:
        fx0, fx1, fx2 = _smooth(XD, m.C_v[0], m.C_d[0], m.eps_f)
        fy0, fy1, fy2 = _smooth(YD, m.C_v[1], m.C_d[1], m.eps_f)
        T = T + c_fx.d0 * fx0 + c_fy.d0 * fy0
        Tx = Tx + c_fx.d1 * fx0 + c_fy.d1 * fy0
        Txx = Txx + c_fx.d2 * fx0 + c_fy.d2 * fy0
        Txd = Txd + c_fx.d0 * fx1
        Tyd = Tyd + c_fy.d0 * fy1
        Tx_xd = Tx_xd + c_fx.d1 * fx1
        Tx_yd = Tx_yd + c_fy.d1 * fy1
        Txd_xd = Txd_xd + c_fx.d0 * fx2
        Tyd_yd = Tyd_yd + c_fy.d0 * fy2
    # joint friction tau_f(r ẋ + ẏ)
    qd = r.d0 * XD + YD
    f0, f1, f2 = _smooth(qd, m.F_v, m.F_c, m.eps_f)
    rx = r.d1 * XD  # ∂q̇/∂x
    T = T + f0
    Tx = Tx + f1 * rx
    Txx = Txx + f2 * rx * rx + f1 * r.d2 * XD
    Txd = Txd + f1 * r.d0
    Tyd = Tyd + f1
    Tx_xd = Tx_xd + f2 * rx * r.d0 + f1 * r.d1
    Tx_yd = Tx_yd + f2 * rx
    Txd_xd = Txd_xd + f2 * r.d0 * r.d0
    Txd_yd = Txd_yd + f2 * r.d0
    Tyd_yd = Tyd_yd + f2
    Tax, Tay = c_ax.d0, c_ay.d0
    Tx_ax, Tx_ay = c_ax.d1, c_ay.d1

    # outer function of (tau, h): energy quadrature and the force rows
    tmax = torch.tensor(lim.tau_max, dtype=DTYPE)
    tmin = torch.tensor(lim.tau_min, dtype=DTYPE)
    if cfg.cost.quadrature == "left":
        ce = torch.stack([tr.weights[0] / tmax**2, torch.zeros(2, dtype=DTYPE)])  # (E, I)
    else:
        ce = (0.5 * tr.weights[0] / tmax**2).expand(2, 2)
    rho_f, w_f = rows("force", (4, N, 2))  # blocks: start ≤ max, start ≥ min, end ≤ max, end ≥ min
    rho_up = rho_f[:, 0::2].permute(0, 2, 1, 3)  # (b, N, E, I)
    rho_lo = rho_f[:, 1::2].permute(0, 2, 1, 3)
    w_up = w_f[0::2].permute(1, 0, 2)  # (N, E, I)
    w_lo = w_f[1::2].permute(1, 0, 2)
    mu4 = mu[:, None, None, None]
    t_up, a_up = _active(rho_up, (T - tmax) / tmax, mu4)
    t_lo, a_lo = _active(rho_lo, (tmin - T) / -tmin, mu4)
    hE = h[..., None, None]
    ceT = ce * T
    alpha = w_up * t_up / tmax + w_lo * t_lo / tmin + 2.0 * hE * ceT  # ∂F/∂tau
    beta = mu4 * (w_up * a_up / tmax**2 + w_lo * a_lo / tmin**2) + 2.0 * hE * ce  # ∂²F/∂tau²
    gamma = 2.0 * ceT  # ∂²F/∂tau∂h
    value = value + (hE * ceT * T).sum((1, 2, 3))
    value = value + ((w_up * t_up * t_up + w_lo * t_lo * t_lo).sum((1, 2, 3))) * inv2mu

    # gradient (b, N, E, I, 6) of tau in w = (x, ẋ, ẏ, a_x, a_y, h)
    zero = torch.zeros_like(T)
    gT = torch.stack([Tx, Txd, Tyd, Tax.expand_as(T), Tay.expand_as(T), zero], -1)
    gw = (alpha[..., None] * gT).sum(-2)  # (b, N, E, 6)
    gw[..., 5] += (ceT * T).sum(-1)
    Hw = (gT * beta[..., None]).transpose(-1, -2) @ gT  # Σ_I β ∇τ ∇τᵀ, (b, N, E, 6, 6)
    for i, j, val in (
        (0, 0, Txx),
        (0, 1, Tx_xd),
        (0, 2, Tx_yd),
        (0, 3, Tx_ax.expand_as(T)),
        (0, 4, Tx_ay.expand_as(T)),
        (1, 1, Txd_xd),
        (1, 2, Txd_yd),
        (2, 2, Tyd_yd),
    ):
        _sym(Hw, i, j, (alpha * val).sum(-1))
    gvec = (gamma[..., None] * gT).sum(-2)  # (b, N, E, 6)
    Hw[..., 5, :] += gvec
    Hw[..., :, 5] += gvec

    # chain rule to u: start w = u[0, 2, 3, 4, 5, 6]; end w = (x1, ẋ1, ẏ1, a_x, a_y, h)
    Jw = Xk.new_zeros(b, N, 2, 6, 7)
    for row, col in enumerate((IX, IXD, IYD, IAX, IAY, IH)):
        Jw[:, :, 0, row, col] = 1.0
    Jw[:, :, 1, 0, IX] = 1.0
    Jw[:, :, 1, 0, IXD] = h
    Jw[:, :, 1, 0, IAX] = 0.5 * h * h
    Jw[:, :, 1, 0, IH] = xd + h * ax
    Jw[:, :, 1, 1, IXD] = 1.0
    Jw[:, :, 1, 1, IAX] = h
    Jw[:, :, 1, 1, IH] = ax
    Jw[:, :, 1, 2, IYD] = 1.0
    Jw[:, :, 1, 2, IAY] = h
    Jw[:, :, 1, 2, IH] = ay
    Jw[:, :, 1, 3, IAX] = 1.0
    Jw[:, :, 1, 4, IAY] = 1.0
    Jw[:, :, 1, 5, IH] = 1.0
    JwT = Jw.transpose(-1, -2)
    G += (JwT @ gw[..., None])[..., 0].sum(2)
    H += (JwT @ (Hw @ Jw)).sum(2)
    # curvature of the end state: ∂²x1 = (ẋ,h): 1, (a_x,h): h, (h,h): a_x; ∂²ẋ1 = (a_x,h): 1; ...
    ge = gw[:, :, 1]
    _sym(H, IXD, IH, ge[..., 0])
    _sym(H, IAX, IH, ge[..., 0] * h + ge[..., 1])
    _sym(H, IH, IH, ge[..., 0] * ax)
    _sym(H, IAY, IH, ge[..., 2])

    # --- kinetic energy and travel time ---------------------------------------------------
    cv = tr.weights[1] / lim.v_max**2
    for iv, ia, V, a in ((IXD, IAX, xd, ax), (IYD, IAY, yd, ay)):
        if cfg.cost.quadrature == "left":
            value = value + cv * (h * V * V).sum(-1)
            G[..., iv] += 2.0 * cv * h * V
            G[..., IH] += cv * V * V
            _sym(H, iv, iv, 2.0 * cv * h)
            _sym(H, iv, IH, 2.0 * cv * V)
        else:
            # ∫_0^h (V + t a)² dt = h V² + h² V a + h³ a² / 3
            h2 = h * h
            value = value + cv * (h * V * V + h2 * V * a + h2 * h * a * a / 3.0).sum(-1)
            G[..., iv] += cv * (2.0 * h * V + h2 * a)
            G[..., ia] += cv * (h2 * V + 2.0 * h2 * h * a / 3.0)
            G[..., IH] += cv * (V * V + 2.0 * h * V * a + h2 * a * a)
            _sym(H, iv, iv, 2.0 * cv * h)
            _sym(H, iv, ia, cv * h2)
            _sym(H, ia, ia, 2.0 * cv * h2 * h / 3.0)
            _sym(H, iv, IH, 2.0 * cv * (V + h * a))
            _sym(H, ia, IH, 2.0 * cv * h * (V + h * a))
            _sym(H, IH, IH, 2.0 * cv * a * (V + h * a))
    w_t = tr.weights[2]
    value = value + w_t * h.sum(-1)
    G[..., IH] += w_t

    # --- rows at the start state of periods 1 … N-1 (sample k of period k) -------------------
    def pad(t: Tensor) -> Tensor:
        """``(b, N-1)`` -> ``(b, N)`` with zero at period 0 (which has no such row)."""
        return torch.cat([t.new_zeros(t.shape[0], 1, *t.shape[2:]), t], 1)

    v_max = lim.v_max
    rho_v, w_v = rows("velocity", (2, N - 1, 2))  # blocks: ≤ v_max, ≥ -v_max
    for i, iv, V in ((0, IXD, xd), (1, IYD, yd)):
        Vi = V[:, 1:] / v_max
        t1, a1 = _active(rho_v[:, 0, :, i], Vi - 1.0, mu2)
        t2, a2 = _active(rho_v[:, 1, :, i], -Vi - 1.0, mu2)
        w1, w2 = w_v[0, :, i], w_v[1, :, i]
        value = value + (w1 * t1 * t1 + w2 * t2 * t2).sum(-1) * inv2mu
        G[..., iv] += pad((w1 * t1 - w2 * t2) / v_max)
        H[..., iv, iv] += pad(mu2 * (w1 * a1 + w2 * a2) / v_max**2)
    rho_w, w_w = rows("workspace", (4, N - 1))  # x ≤ max, x ≥ min, y ≤ max, y ≥ min
    for blk, iu, U, lo_, hi_ in ((0, IX, x, ws.x_min, ws.x_max), (2, IY, y, ws.y_min, ws.y_max)):
        sc = 0.5 * (hi_ - lo_)
        Ui = U[:, 1:]
        t1, a1 = _active(rho_w[:, blk], (Ui - hi_) / sc, mu2)
        t2, a2 = _active(rho_w[:, blk + 1], (lo_ - Ui) / sc, mu2)
        w1, w2 = w_w[blk], w_w[blk + 1]
        value = value + (w1 * t1 * t1 + w2 * t2 * t2).sum(-1) * inv2mu
        G[..., iu] += pad((w1 * t1 - w2 * t2) / sc)
        H[..., iu, iu] += pad(mu2 * (w1 * a1 + w2 * a2) / sc**2)
    kap = _kappa(
        _Jet(P.d0[..., 0], P.d1[..., 0], P.d2[..., 0]),
        _Jet(Q.d0[..., 0], Q.d1[..., 0], Q.d2[..., 0]),
    )
    rho_k, w_k = rows("conditioning", (2, N - 1))  # kappa ≤ max, kappa ≥ min
    s_hi, s_lo = lim.kappa_max, max(lim.kappa_min, 1.0)
    ki = kap.d0[:, 1:]
    t1, a1 = _active(rho_k[:, 0], (ki - lim.kappa_max) / s_hi, mu2)
    t2, a2 = _active(rho_k[:, 1], (lim.kappa_min - ki) / s_lo, mu2)
    w1, w2 = w_k[0], w_k[1]
    value = value + (w1 * t1 * t1 + w2 * t2 * t2).sum(-1) * inv2mu
    dk = pad(w1 * t1 / s_hi - w2 * t2 / s_lo)  # ∂F/∂kappa
    ddk = pad(mu2 * (w1 * a1 / s_hi**2 + w2 * a2 / s_lo**2))  # ∂²F/∂kappa²
    G[..., IX] += dk * kap.d1
    H[..., IX, IX] += ddk * kap.d1 * kap.d1 + dk * kap.d2

    # --- passages at their samples k_l (start of period k_l) ---------------------------------
    if tr.n_passages:
        idx = list(tr.passage_indices)
        diff = Xk[:, idx] - data.passages  # (b, P, 2)
        Gp = Xk.new_zeros(b, len(idx), 2)
        Hp = Xk.new_zeros(b, len(idx), 2, 2)
        if tr.exact_passages:
            sg = sigma.reshape(b, -1, 2)
            value = value + (sg * diff + 0.5 * mu[:, None, None] * diff * diff).sum((1, 2))
            Gp += sg + mu[:, None, None] * diff
            Hp[..., 0, 0] += mu[:, None]
            Hp[..., 1, 1] += mu[:, None]
        else:
            tol = lim.tol_pass
            rho_p, w_p = rows("passage", (len(idx),))
            gp = ((diff * diff).sum(-1) - tol * tol) / (2.0 * tol)
            tp, ap = _active(rho_p, gp, mu2)
            value = value + (w_p * tp * tp).sum(-1) * inv2mu
            Gp += (w_p * tp)[..., None] * diff / tol
            Hp += (w_p * ap * mu2 / (tol * tol))[..., None, None] * (
                diff[..., :, None] * diff[..., None, :]
            )
            Hp[..., 0, 0] += w_p * tp / tol
            Hp[..., 1, 1] += w_p * tp / tol
        G[:, idx, IX : IY + 1] += Gp
        H[:, idx, IX : IY + 1, IX : IY + 1] += Hp
    H = 0.5 * (H + H.transpose(-1, -2))
    return value, G, H
