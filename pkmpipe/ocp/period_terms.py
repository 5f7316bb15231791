"""The terms of the per-period augmented-Lagrangian block that are the same on every machine
(any task dimension ``d``), in closed form, and the block they accumulate into.

A machine's closed-form period derivatives (:mod:`pkmpipe.ocp.period_derivatives`, the
biglide's; :mod:`pkmpipe.ocp.stewart_derivatives`, the Stewart platform's) differentiate the
forces and the condition number their own way; the rest is written here once:

- :func:`force_terms`: the energy cost and the force rows as a function of the forces at both
  ends of every period and the period, with its first and second partial derivatives;
- :func:`kinetic_and_time`: the kinetic-energy quadrature and the travel-time cost;
- :func:`box_rows`: the workspace and velocity rows at the periods' first samples;
- :func:`conditioning_terms`: the conditioning rows as a function of ``kappa``;
- :func:`passages`: the passage rows (tolerance) or terms (exact).

Each AL row enters as ``w_i (max(0, rho_i + mu g_i)² - rho_i²) / (2 mu)`` (SPEC §5). The rows of
``g`` and ``s`` are those of :func:`pkmpipe.ocp.transcription.evaluate_periods`, in its layout.
Layout: small axes lead (gradient ``(m, b, N)``, Hessian ``(m, m, b, N)``) so that every
operation runs on contiguous ``(b, N)`` blocks.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription

Tensor = torch.Tensor


@dataclass(frozen=True)
class Slots:
    """Where a block stores each local variable of ``u_k = (X_k, Ẋ_k, v_k, h_k)``: the rows of
    its gradient (and Hessian) holding ``X``, ``Ẋ``, ``v`` (one per axis) and ``h``."""

    X: tuple[int, ...]
    Xd: tuple[int, ...]
    v: tuple[int, ...]
    h: int

    @staticmethod
    def natural(d: int) -> Slots:
        """``u_k``'s own order, ``m = 3 d + 1`` rows."""
        return Slots(tuple(range(d)), tuple(range(d, 2 * d)), tuple(range(2 * d, 3 * d)), 3 * d)

    @property
    def order(self) -> tuple[int, ...]:
        """The storage row of every entry of ``u_k``, in ``u_k``'s order."""
        return (*self.X, *self.Xd, *self.v, self.h)


@functools.cache
def _gather(slots: Slots, upper: bool) -> tuple[Tensor, Tensor]:
    """Indices of the gradient rows and of the flat Hessian entries behind ``u_k``'s order."""
    order = slots.order
    m = len(order)
    if upper:
        flat = [m * min(i, j) + max(i, j) for i in order for j in order]
    else:
        flat = [m * i + j for i in order for j in order]
    return torch.tensor(order), torch.tensor(flat)


@functools.cache
def _hess_index(
    m: int, upper: bool, rows: tuple[int, ...], cols: tuple[int, ...]
) -> tuple[Tensor, Tensor | None]:
    """Flat Hessian indices of the entries ``(rows[n], cols[n])`` and, for a block kept in full
    with off-diagonal entries, of their mirrors (else ``None``)."""
    pairs = list(zip(rows, cols, strict=True))
    if upper:
        return torch.tensor([m * min(i, j) + max(i, j) for i, j in pairs]), None
    diagonal = {i == j for i, j in pairs}
    if len(diagonal) > 1:
        raise ValueError(f"Hessian entries {pairs}: either all on the diagonal or all off it")
    first = torch.tensor([m * i + j for i, j in pairs])
    if diagonal == {True}:
        return first, None
    return first, torch.tensor([m * j + i for i, j in pairs])


class PeriodBlock:
    """Gradient ``G`` ``(m, b, N)`` and Hessian ``H`` ``(m, m, b, N)`` of every period's AL
    terms, accumulated in place in the storage order ``slots``; ``upper``: the Hessian kept by
    its upper triangle (entry ``(min(i, j), max(i, j))``), else in full (both triangles)."""

    def __init__(self, slots: Slots, b: int, N: int, like: Tensor, upper: bool) -> None:
        m = len(slots.order)
        self.slots, self.upper = slots, upper
        self.G = like.new_zeros(m, b, N)
        self.H = like.new_zeros(m, m, b, N)

    def grad(self, i: int, val: Tensor | float) -> None:
        self.G[i] += val

    def hess(self, i: int, j: int, val: Tensor | float) -> None:
        """Add ``val`` to the Hessian's entry ``(i, j)`` and to its mirror ``(j, i)``."""
        if self.upper:
            self.H[min(i, j), max(i, j)] += val
            return
        self.H[i, j] += val
        if i != j:
            self.H[j, i] += val

    def add_grad(self, rows: tuple[int, ...], vals: Tensor) -> None:
        """Add ``vals[n]`` (``(n, b, N)``) to the gradient's row ``rows[n]``."""
        self.G.index_add_(0, _rows(rows), vals)

    def add_hess(self, rows: tuple[int, ...], cols: tuple[int, ...], vals: Tensor) -> None:
        """Add ``vals[n]`` (``(n, b, N)``) to the Hessian's entry ``(rows[n], cols[n])`` and
        its mirror, distinct entries, all on the diagonal or all off it."""
        m, b, N = self.G.shape
        first, mirror = _hess_index(m, self.upper, rows, cols)
        flat = self.H.view(m * m, b, N)
        flat.index_add_(0, first, vals)
        if mirror is not None:
            flat.index_add_(0, mirror, vals)

    def result(self) -> tuple[Tensor, Tensor]:
        """Gradient ``(b, N, m)`` and symmetric Hessian ``(b, N, m, m)`` in ``u_k``'s order."""
        m, b, N = self.G.shape
        if not self.upper and self.slots == Slots.natural((m - 1) // 3):
            return self.G.permute(1, 2, 0).contiguous(), self.H.permute(2, 3, 0, 1).contiguous()
        rows, flat = _gather(self.slots, self.upper)
        H = self.H.view(m * m, b, N)[flat].permute(1, 2, 0).reshape(b, N, m, m)
        return self.G[rows].permute(1, 2, 0).contiguous(), H


@functools.cache
def _rows(rows: tuple[int, ...]) -> Tensor:
    return torch.tensor(rows)


def _active(rho: Tensor, g: Tensor, mu: Tensor) -> tuple[Tensor, Tensor]:
    """``t = max(0, rho + mu g)`` and the indicator of ``t > 0``."""
    t = torch.clamp(rho + mu * g, min=0.0)
    return t, torch.sign(t)  # t >= 0: sign is the 0/1 indicator, without a dtype conversion


def _pad(t: Tensor) -> Tensor:
    """``(..., N-1)`` -> ``(..., N)`` with a zero for period 0 (it has no sample rows)."""
    return torch.cat([t.new_zeros(*t.shape[:-1], 1), t], -1)


@dataclass(frozen=True)
class ForceTerms:
    """``Phi(tau, h)``, the energy cost and the force rows of every period as a function of the
    forces ``tau`` at its start and end, ``(E, I, b, N)`` (end, actuator), and of ``h``.

    ``value`` ``(b,)``; ``alpha = ∂Phi/∂tau``, ``beta = ∂²Phi/∂tau²`` (diagonal: each row is
    one force's), ``gamma = ∂²Phi/∂tau∂h``, each ``(E, I, b, N)``; ``dh = ∂Phi/∂h`` ``(b, N)``.
    """

    value: Tensor
    alpha: Tensor
    beta: Tensor
    gamma: Tensor
    dh: Tensor


def force_terms(
    tr: Transcription, T: Tensor, h: Tensor, rho: Tensor, w: Tensor, mu: Tensor
) -> ForceTerms:
    """:class:`ForceTerms` at the forces ``T`` ``(E, I, b, N)`` (N), periods ``h`` ``(b, N)``
    (s), multipliers ``rho`` ``(b, m_ineq)``, row weights ``w`` ``(m_ineq,)``, penalties
    ``mu`` ``(b,)``: ``Σ_ends h c_e tau²`` (the quadrature's weights ``c_e``) and the rows
    ``(tau - tau_max)/tau_max``, ``(tau_min - tau)/(-tau_min)``."""
    cfg, lim = tr.config, tr.config.limits
    b, N = h.shape
    n_act = T.shape[1]
    tmax = torch.tensor(lim.tau_max, dtype=DTYPE)[:, None, None]  # (I, 1, 1)
    tmin = torch.tensor(lim.tau_min, dtype=DTYPE)[:, None, None]
    if cfg.cost.quadrature == "left":
        ce = torch.stack([tr.weights[0] / tmax**2, torch.zeros_like(tmax)])  # (E, I, 1, 1)
    else:
        ce = (0.5 * tr.weights[0] / tmax**2).expand(2, n_act, 1, 1)
    sl = tr.layout().ineq["force"]
    # blocks (start <= max, start >= min, end <= max, end >= min) -> (E, up/lo, I, b, N)
    rho_f = rho[:, sl].reshape(b, 2, 2, N, n_act).permute(1, 2, 4, 0, 3).contiguous()
    w_f = w[sl].reshape(2, 2, N, n_act).permute(0, 1, 3, 2)[..., None, :].contiguous()
    mu_ = mu[:, None]
    t_up, a_up = _active(rho_f[:, 0], (T - tmax) / tmax, mu_)
    t_lo, a_lo = _active(rho_f[:, 1], (tmin - T) / -tmin, mu_)
    ceT = ce * T
    wt_up, wt_lo = w_f[:, 0] * t_up, w_f[:, 1] * t_lo
    dh = (ceT * T).sum((0, 1))
    value = (h * dh).sum(-1)
    value = value + (wt_up * t_up + wt_lo * t_lo).sum((0, 1, 3)) * (0.5 / mu)
    return ForceTerms(
        value=value,
        alpha=wt_up / tmax + wt_lo / tmin + 2.0 * h * ceT,
        beta=mu_ * (w_f[:, 0] * a_up / tmax**2 + w_f[:, 1] * a_lo / tmin**2) + 2.0 * h * ce,
        gamma=2.0 * ceT,
        dh=dh,
    )


def kinetic_and_time(acc: PeriodBlock, tr: Transcription, u: Tensor, h: Tensor) -> Tensor:
    """Kinetic-energy quadrature ``Σ_a w_v/v_a² ∫ Ẋ_a²`` and travel-time cost ``w_t Σ h`` of
    every period at ``u = (X, Ẋ, v)`` ``(3 d, b, N)``, ``h`` ``(b, N)``; returns their value
    ``(b,)``."""
    cfg, s = tr.config, acc.slots
    d = len(s.X)
    vs = cfg.limits.velocity_limits(tr.machine)
    cv = torch.tensor([tr.weights[1] / v**2 for v in vs], dtype=DTYPE)[:, None, None]
    V, a = u[d : 2 * d], u[2 * d : 3 * d]  # (d, b, N)
    at_h = (s.h,) * d
    value = tr.weights[2] * h.sum(-1)
    acc.grad(s.h, tr.weights[2])
    if cfg.cost.quadrature == "left":
        cvh = cv * h
        per_axis = (cvh * V * V).sum(-1)
        acc.add_grad(s.Xd, 2.0 * cvh * V)
        dh = cv * V * V
        acc.add_hess(s.Xd, s.Xd, 2.0 * cvh)
        acc.add_hess(s.Xd, at_h, 2.0 * cv * V)
        dhh = None
    else:
        # ∫_0^h (V + t a)² dt = h V² + h² V a + h³ a² / 3
        h2 = h * h
        Vha = V + h * a
        per_axis = cv[..., 0] * (h * V * V + h2 * V * a + h2 * h * a * a / 3.0).sum(-1)
        acc.add_grad(s.Xd, cv * (2.0 * h * V + h2 * a))
        acc.add_grad(s.v, cv * h2 * (V + 2.0 * h * a / 3.0))
        dh = cv * Vha * Vha
        acc.add_hess(s.Xd, s.Xd, 2.0 * cv * h)
        acc.add_hess(s.Xd, s.v, cv * h2)
        acc.add_hess(s.v, s.v, 2.0 * cv * h2 * h / 3.0)
        acc.add_hess(s.Xd, at_h, 2.0 * cv * Vha)
        acc.add_hess(s.v, at_h, 2.0 * cv * h * Vha)
        dhh = 2.0 * cv * a * Vha
    for ax in range(d):  # the sums over the axes, axis by axis
        value = value + per_axis[ax]
        acc.grad(s.h, dh[ax])
        if dhh is not None:
            acc.hess(s.h, s.h, dhh[ax])
    return value


def box_rows(
    acc: PeriodBlock, tr: Transcription, u: Tensor, rho: Tensor, w: Tensor, mu: Tensor
) -> Tensor:
    """Workspace rows ``(X_a - hi_a)/s_a``, ``(lo_a - X_a)/s_a`` (``s_a`` half the range) and
    velocity rows ``±Ẋ_a/v_a - 1`` at samples ``1 … N-1``, each the first of its period, at
    ``u = (X, Ẋ, v)`` ``(3 d, b, N)``; returns their value ``(b,)``.

    Period 0 has no such rows: its multipliers and weights are padded with zeros, so every
    operation runs on whole ``(b, N)`` blocks.
    """
    lim, ws, layout = tr.config.limits, tr.config.workspace, tr.layout()
    d = len(acc.slots.X)
    b, N = u.shape[1:]
    mu2 = mu[:, None]
    # boxes on (X, Ẋ), layout (up/lo, axis, b, N)
    sl_v, sl_w = layout.ineq["velocity"], layout.ineq["workspace"]
    rows = _pad(
        torch.cat(
            [
                rho[:, sl_w].reshape(b, d, 2, N - 1).permute(2, 1, 0, 3),  # (b, axis, up/lo, k)
                rho[:, sl_v].reshape(b, 2, N - 1, d).permute(1, 3, 0, 2),  # (b, up/lo, k, axis)
            ],
            1,
        )
    )
    wts = _pad(
        torch.cat(
            [
                w[sl_w].reshape(d, 2, N - 1).transpose(0, 1),
                w[sl_v].reshape(2, N - 1, d).transpose(1, 2),
            ],
            1,
        )
    )[:, :, None]  # (up/lo, axis, 1, N)
    vs = lim.velocity_limits(tr.machine)
    half = [0.5 * (hi - lo) for lo, hi in zip(ws.lower, ws.upper, strict=True)]
    lo = torch.tensor([*ws.lower, *(-v for v in vs)], dtype=DTYPE)[:, None, None]
    hi = torch.tensor([*ws.upper, *vs], dtype=DTYPE)[:, None, None]
    scale = torch.tensor([*half, *vs], dtype=DTYPE)[:, None, None]
    x = u[: 2 * d]
    t1, a1 = _active(rows[0], (x - hi) / scale, mu2)
    t2, a2 = _active(rows[1], (lo - x) / scale, mu2)
    w1t, w2t = wts[0] * t1, wts[1] * t2
    value = (w1t * t1 + w2t * t2).sum((0, 2)) * (0.5 / mu)
    rows_x = acc.slots.X + acc.slots.Xd
    acc.add_grad(rows_x, (w1t - w2t) / scale)
    acc.add_hess(rows_x, rows_x, mu2 * (wts[0] * a1 + wts[1] * a2) / scale**2)
    return value


def conditioning_terms(
    tr: Transcription, kappa: Tensor, rho: Tensor, w: Tensor, mu: Tensor
) -> tuple[Tensor, Tensor, Tensor]:
    """The conditioning rows ``(kappa - kappa_max)/kappa_max``,
    ``(kappa_min - kappa)/max(kappa_min, 1)`` at samples ``1 … N-1`` as a function of the
    condition numbers ``kappa`` ``(b, N)`` at every period's first sample (period 0's is not
    used: zero multipliers and weights there): their value ``(b,)`` and the derivatives
    ``∂/∂kappa``, ``∂²/∂kappa²`` ``(b, N)``."""
    lim = tr.config.limits
    b, N = kappa.shape
    sl = tr.layout().ineq["conditioning"]
    rho_k, w_k = _pad(rho[:, sl].reshape(b, 2, N - 1)), _pad(w[sl].reshape(2, N - 1))
    s_hi, s_lo = lim.kappa_max, max(lim.kappa_min, 1.0)
    mu2 = mu[:, None]
    t1, a1 = _active(rho_k[:, 0], (kappa - lim.kappa_max) / s_hi, mu2)
    t2, a2 = _active(rho_k[:, 1], (lim.kappa_min - kappa) / s_lo, mu2)
    w1t, w2t = w_k[0] * t1, w_k[1] * t2
    value = (w1t * t1 + w2t * t2).sum(-1) * (0.5 / mu)
    dk = w1t / s_hi - w2t / s_lo
    ddk = mu2 * (w_k[0] * a1 / s_hi**2 + w_k[1] * a2 / s_lo**2)
    return value, dk, ddk


def passages(
    acc: PeriodBlock,
    tr: Transcription,
    Xk: Tensor,
    data: BatchData,
    rho: Tensor,
    sigma: Tensor,
    w: Tensor,
    mu: Tensor,
) -> Tensor:
    """Passage rows ``(|X - p|² - tol²)/(2 tol)`` (``tol_pass > 0``) or terms ``X - p = 0``
    (exact) at their samples ``k_l``, the first of period ``k_l``, with ``Xk`` ``(b, N, d)``
    (m); returns their value ``(b,)``."""
    b, N, d = Xk.shape
    sx = acc.slots.X
    idx = list(tr.passage_indices)
    diff = Xk[:, idx] - data.passages  # (b, P, d)
    mu2 = mu[:, None]

    def scatter(vals: Tensor) -> Tensor:
        """``(n, b, P)`` at the passages' samples -> ``(n, b, N)``."""
        out = Xk.new_zeros(vals.shape[0], b, N)
        out[:, :, idx] = vals
        return out

    if tr.exact_passages:
        sg = sigma.reshape(b, -1, d)
        value = (sg * diff + 0.5 * mu[:, None, None] * diff * diff).sum((1, 2))
        acc.add_grad(sx, scatter((sg + mu[:, None, None] * diff).permute(2, 0, 1)))
        acc.add_hess(sx, sx, scatter(mu2.expand(b, len(idx))[None]).expand(d, b, N))
        return value
    # (|d|² - tol²) / (2 tol) <= 0: gradient d / tol, Hessian I / tol
    tol = tr.config.limits.tol_pass
    sl = tr.layout().ineq["passage"]
    rho_p, w_p = rho[:, sl], w[sl]
    tp, ap = _active(rho_p, ((diff * diff).sum(-1) - tol * tol) / (2.0 * tol), mu2)
    wt = w_p * tp
    value = (wt * tp).sum(-1) * (0.5 / mu)
    dx = (diff / tol).permute(2, 0, 1)  # (d, b, P)
    acc.add_grad(sx, scatter(wt * dx))
    c2dx = w_p * ap * mu2 * dx
    acc.add_hess(sx, sx, scatter(c2dx * dx + wt / tol))
    if d > 1:
        i, j = torch.triu_indices(d, d, 1).tolist()
        rows, cols = tuple(sx[k] for k in i), tuple(sx[k] for k in j)
        acc.add_hess(rows, cols, scatter(c2dx[i] * dx[j]))
    return value
