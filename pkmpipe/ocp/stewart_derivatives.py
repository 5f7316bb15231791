"""Closed-form value, gradient and Hessian of ALD's per-period AL terms on the Gough–Stewart
platform: its fast path (:meth:`pkmpipe.machine.stewart.Stewart.period_derivatives`), the contract
of :func:`pkmpipe.ocp.period_autodiff.period_al_derivatives_autodiff` (which it matches to
round-off, tests) without automatic differentiation but for ``kappa`` at the samples where a
conditioning row is active (usually none).

Every AL term is a function of one period's ``u_k = (X_k, Ẋ_k, v_k, h_k)`` (``m = 3 d + 1 = 19``):

- the energy cost and the force rows, ``Phi(tau_k^-, tau_k^+, h_k)`` with the forces at both ends
  of the period (:func:`pkmpipe.machine.stewart_derivatives.inverse_dynamics_derivatives` gives
  ``∂tau/∂z`` and ``Σ_i (∂Phi/∂tau_i) ∇²tau_i`` at ``z = (X, Ẋ, v)``); the end state
  ``step_exact(X_k, Ẋ_k, v_k, h_k)`` is chained in closed form;
- the kinetic-energy quadrature and the travel-time cost (polynomials);
- the velocity, workspace, conditioning and passage rows at the period's first sample.

Layout: small axes lead (gradient ``(m, b, N)``, Hessian ``(m, m, b, N)``, both triangles) so
that every operation runs on contiguous ``(b, N)`` blocks. The rows of ``g`` and ``s`` are those
of :func:`pkmpipe.ocp.transcription.evaluate_periods`, in its layout.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from pkmpipe.machine.base import Machine
from pkmpipe.machine.stewart import Stewart
from pkmpipe.machine.stewart_derivatives import _mtm, inverse_dynamics_derivatives
from pkmpipe.ocp.augmented_lagrangian import RowJacobians, period_weights
from pkmpipe.ocp.period_derivatives import _active
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription

Tensor = torch.Tensor
D = 6
IX, IXD, IV, IH = slice(0, 6), slice(6, 12), slice(12, 18), 18
M = 3 * D + 1


def period_al_derivatives_stewart(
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
    """Per-row value ``(b,)``, gradient ``(b, N, 19)`` and Hessian ``(b, N, 19, 19)`` of the AL
    terms of every period in ``u_k = (X_k, Ẋ_k, v_k, h_k)``; parameters as
    :func:`pkmpipe.ocp.period_autodiff.period_al_derivatives_autodiff` (``Xk, Xdk, vk``
    ``(b, N, 6)``, ``hk`` ``(b, N)``, multipliers, penalties, row weights with the travel-time
    row masked out: :class:`ValueError` otherwise)."""
    machine = tr.machine
    if not isinstance(machine, Stewart):
        raise TypeError(
            f"these closed-form period derivatives are the Stewart platform's; machine.kind = "
            f"{machine.kind}: use pkmpipe.ocp.period_autodiff"
        )
    if tr.signed_conditioning:
        raise NotImplementedError("the signed conditioning row is not covered")
    w = period_weights(tr, weights)
    with torch.no_grad():
        return _derivatives(tr, Xk, Xdk, vk, hk, data, rho, sigma, mu, w, None)


def period_al_row_derivatives_stewart(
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
    select: Callable[[Tensor], Tensor],
) -> tuple[Tensor, Tensor, Tensor, RowJacobians]:
    """:func:`period_al_derivatives_stewart` and the inequality rows (:class:`RowJacobians`),
    ``select`` mapping their values ``g`` to the rows asked for. The force rows' Jacobians come
    from the block's ``∂tau/∂z``; the conditioning rows' only where asked (``kappa``'s gradient
    by automatic differentiation)."""
    if tr.signed_conditioning:
        raise NotImplementedError("the signed conditioning row is not covered")
    w = period_weights(tr, weights)
    out: dict[str, Tensor] = {}
    with torch.no_grad():
        f, G, H = _derivatives(tr, Xk, Xdk, vk, hk, data, rho, sigma, mu, w, out)
        u = torch.cat([Xk, Xdk, vk], -1).permute(2, 0, 1)
        g = _rows_values(tr, u, hk, out, data)
        want = select(g)
        Ju, period = _rows_jacobian(tr, u, hk, out["T"], data, want)
    return f, G, H, RowJacobians(g, want, Ju, period)


def _derivatives(
    tr: Transcription,
    Xk: Tensor,
    Xdk: Tensor,
    vk: Tensor,
    hk: Tensor,
    data: BatchData,
    rho: Tensor,
    sigma: Tensor,
    mu: Tensor,
    w: Tensor,
    out: dict[str, Tensor] | None,
) -> tuple[Tensor, Tensor, Tensor]:
    b, N = hk.shape
    G = hk.new_zeros(M, b, N)
    H = hk.new_zeros(M, M, b, N)
    u = torch.cat([Xk, Xdk, vk], -1).permute(2, 0, 1).contiguous()  # (18, b, N)
    h = hk.contiguous()
    value = -(w * rho * rho).sum(-1) * (0.5 / mu)
    value = value + _forces(G, H, tr, u, h, rho, w, mu, out)
    value = value + _kinetic_and_time(G, H, tr, u, h)
    value = value + _sample_rows(G, H, tr, u, rho, w, mu, out)
    if tr.n_passages:
        value = value + _passages(G, H, tr, u, data, rho, sigma, w, mu)
    return value, G.permute(1, 2, 0).contiguous(), H.permute(2, 3, 0, 1).contiguous()


def _forces(
    G: Tensor,
    H: Tensor,
    tr: Transcription,
    u: Tensor,
    h: Tensor,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
    out: dict[str, Tensor] | None = None,
) -> Tensor:
    """Energy quadrature and force rows at both ends of every period; returns their value (and
    puts the forces ``(6, 2, b, N)`` and their Jacobian ``∂tau/∂z`` ``(6, 18, 2, b, N)`` at both
    ends in ``out["tau"]``, ``out["T"]``)."""
    cfg, lim = tr.config, tr.config.limits
    b, N = h.shape
    X, Xd, v = u[IX], u[IXD], u[IV]
    X1 = X + h * Xd + 0.5 * h * h * v
    Xd1 = Xd + h * v
    tmax = torch.tensor(lim.tau_max, dtype=DTYPE)[:, None, None, None]  # (I, 1, 1, 1)
    tmin = torch.tensor(lim.tau_min, dtype=DTYPE)[:, None, None, None]
    w_e = tr.weights[0]
    if cfg.cost.quadrature == "left":
        ce = torch.stack([w_e / tmax**2, 0.0 * tmax], 1)  # (I, E, 1, 1, 1)
    else:
        ce = (0.5 * w_e / tmax**2)[:, None].expand(-1, 2, -1, -1, -1)
    ce = ce[..., 0]  # (I, E, 1, 1)
    tmax, tmin = tmax[..., 0], tmin[..., 0]  # (I, 1, 1)
    sl = tr.layout().ineq["force"]
    # blocks (start <= max, start >= min, end <= max, end >= min) -> (s, I, E, b, N)
    rho_f = rho[:, sl].reshape(b, 2, 2, N, D).permute(2, 4, 1, 0, 3)
    w_f = w[sl].reshape(2, 2, N, D).permute(1, 3, 0, 2)[..., None, :]
    mu_ = mu[:, None]
    parts: dict[str, Tensor] = {}

    def outer(tau: Tensor) -> Tensor:
        T = tau.reshape(D, 2, b, N)
        t_up, a_up = _active(rho_f[0], (T - tmax[..., None]) / tmax[..., None], mu_)
        t_lo, a_lo = _active(rho_f[1], (tmin[..., None] - T) / -tmin[..., None], mu_)
        wt_up, wt_lo = w_f[0] * t_up, w_f[1] * t_lo
        ceT = ce * T
        parts["value"] = (h * (ceT * T).sum((0, 1))).sum(-1) + (wt_up * t_up + wt_lo * t_lo).sum(
            (0, 1, 3)
        ) * (0.5 / mu)
        tm, tn = tmax[..., None], tmin[..., None]
        parts["beta"] = mu_ * (w_f[0] * a_up / tm**2 + w_f[1] * a_lo / tn**2) + 2.0 * h * ce
        parts["gamma"] = 2.0 * ceT
        parts["dh"] = (ceT * T).sum((0, 1))
        parts["alpha"] = wt_up / tm + wt_lo / tn + 2.0 * h * ceT
        return parts["alpha"].reshape(D, -1)

    Xe, Xde, ve = (torch.stack([a, a1], 1).reshape(D, -1) for a, a1 in ((X, X1), (Xd, Xd1), (v, v)))
    machine = tr.machine
    assert isinstance(machine, Stewart)
    r = inverse_dynamics_derivatives(machine, Xe, Xde, ve, outer)
    alpha, beta, gamma = parts["alpha"], parts["beta"], parts["gamma"]
    T = r.T.reshape(D, 18, 2, b, N)
    if out is not None:
        out["T"], out["tau"] = T, r.tau.reshape(D, 2, b, N)
    Gz = _mtm(alpha[:, None], T)[0]  # (18, E, b, N)
    Kz = _mtm(gamma[:, None], T)[0]
    bT = (beta[:, None] * T).reshape(D, 18, -1)
    Hz = (r.H + _mtm(bT, r.T)).reshape(18, 18, 2, b, N)
    G[IH] += parts["dh"]
    # start of the period: z = u[0:18]
    G[:18] += Gz[:, 0]
    H[:18, :18] += Hz[:, :, 0]
    H[:18, IH] += Kz[:, 0]
    H[IH, :18] += Kz[:, 0]
    _end_state(G, H, Gz[:, 1], Hz[:, :, 1], Kz[:, 1], h, [X, Xd, v])
    return parts["value"]


def _end_state(
    G: Tensor, H: Tensor, Gz: Tensor, Hz: Tensor, Kz: Tensor, h: Tensor, col: list[Tensor]
) -> None:
    """Chain the end state's force terms (gradient ``Gz``, Hessian ``Hz``, ``∂²/∂z∂h`` ``Kz`` in
    ``z1 = (X + h Ẋ + ½ h² v, Ẋ + h v, v)``) to ``u``, with ``z1``'s own curvature."""
    v = col[2]
    Ku = _pull_vector(Kz, h, col)
    G += _pull_vector(Gz, h, col)
    H += _pull_vector(_pull_vector(Hz, h, col).transpose(0, 1), h, col)
    H[:, IH] += Ku
    H[IH, :] += Ku
    # ∂²X1/∂Ẋ∂h = I, ∂²X1/∂v∂h = h I, ∂²X1/∂h² = v, ∂²Ẋ1/∂v∂h = I
    gX, gXd = Gz[IX], Gz[IXD]
    cv = h * gX + gXd
    H[IXD, IH] += gX
    H[IH, IXD] += gX
    H[IV, IH] += cv
    H[IH, IV] += cv
    H[IH, IH] += (gX * v).sum(0)


def _pull_vector(g: Tensor, h: Tensor, col: list[Tensor]) -> Tensor:
    """``Z1ᵀ g`` along the first axis, ``Z1 = ∂z1/∂u`` ``(18, 19)`` of the end state: rows
    ``X: g_X``, ``Ẋ: h g_X + g_Ẋ``, ``v: ½ h² g_X + h g_Ẋ + g_v``, ``h: g_X·(Ẋ + h v) + g_Ẋ·v``."""
    _, Xd, v = col
    gX, gXd, gv = g[IX], g[IXD], g[IV]
    extra = (1,) * (g.dim() - 3)
    hh = h.reshape(*extra, *h.shape) if extra else h
    rate = (Xd + h * v).reshape(D, *extra, *h.shape)
    acc = v.reshape(D, *extra, *h.shape)
    return torch.cat(
        [
            gX,
            hh * gX + gXd,
            0.5 * hh * hh * gX + hh * gXd + gv,
            ((gX * rate).sum(0) + (gXd * acc).sum(0))[None],
        ]
    )


def _kinetic_and_time(G: Tensor, H: Tensor, tr: Transcription, u: Tensor, h: Tensor) -> Tensor:
    """Kinetic-energy quadrature and travel-time cost; returns their value."""
    vs = torch.tensor(tr.config.limits.velocity_limits(tr.machine), dtype=DTYPE)[:, None, None]
    cv = tr.weights[1] / vs**2  # (D, 1, 1)
    V, a = u[IXD], u[IV]
    value = tr.weights[2] * h.sum(-1)
    G[IH] += tr.weights[2]
    eye = torch.arange(D)
    xd, vv = eye + 6, eye + 12
    if tr.config.cost.quadrature == "left":
        value = value + (cv * h * V * V).sum((0, 2))
        G[IXD] += 2.0 * cv * h * V
        G[IH] += (cv * V * V).sum(0)
        H[xd, xd] += 2.0 * cv * h
        H[xd, IH] += 2.0 * cv * V
        H[IH, xd] += 2.0 * cv * V
        return value
    # ∫_0^h (V + t a)² dt = h V² + h² V a + h³ a² / 3, per axis
    h2 = h * h
    Vha = V + h * a
    value = value + (cv * (h * V * V + h2 * V * a + h2 * h * a * a / 3.0)).sum((0, 2))
    G[IXD] += cv * (2.0 * h * V + h2 * a)
    G[IV] += cv * h2 * (V + 2.0 * h * a / 3.0)
    G[IH] += (cv * Vha * Vha).sum(0)
    H[xd, xd] += 2.0 * cv * h
    H[xd, vv] += cv * h2
    H[vv, xd] += cv * h2
    H[vv, vv] += (2.0 / 3.0) * cv * h2 * h
    H[xd, IH] += 2.0 * cv * Vha
    H[IH, xd] += 2.0 * cv * Vha
    H[vv, IH] += 2.0 * cv * h * Vha
    H[IH, vv] += 2.0 * cv * h * Vha
    H[IH, IH] += (2.0 * cv * a * Vha).sum(0)
    return value


def _sample_rows(
    G: Tensor,
    H: Tensor,
    tr: Transcription,
    u: Tensor,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
    out: dict[str, Tensor] | None = None,
) -> Tensor:
    """Velocity, workspace and conditioning rows at the first sample of periods ``1 … N-1``;
    returns their value. Period 0 (the fixed start) gets zero multipliers and weights."""
    cfg, lim, layout = tr.config, tr.config.limits, tr.layout()
    b, N = u.shape[1:]
    mu2 = mu[:, None]
    inv2mu = 0.5 / mu

    def pad(t: Tensor) -> Tensor:  # (..., N-1) -> (..., N), zero for period 0
        return torch.cat([torch.zeros_like(t[..., :1]), t], -1)

    def box(x: Tensor, rows: Tensor, wts: Tensor, lo: Tensor, hi: Tensor, scale: Tensor) -> tuple:
        """Rows ``(x - hi)/scale <= 0``, ``(lo - x)/scale <= 0`` per axis: value, ∂/∂x, ∂²/∂x²."""
        t1, a1 = _active(rows[0], (x - hi) / scale, mu2)
        t2, a2 = _active(rows[1], (lo - x) / scale, mu2)
        w1t, w2t = wts[0] * t1, wts[1] * t2
        val = (w1t * t1 + w2t * t2).sum((0, 2)) * inv2mu
        return val, (w1t - w2t) / scale, mu2 * (wts[0] * a1 + wts[1] * a2) / scale**2

    eye = torch.arange(D)
    vs = torch.tensor(lim.velocity_limits(tr.machine), dtype=DTYPE)[:, None, None]
    sl = layout.ineq["velocity"]
    rows = pad(rho[:, sl].reshape(b, 2, N - 1, D).permute(1, 3, 0, 2))
    wts = pad(w[sl].reshape(2, N - 1, D).permute(0, 2, 1))[:, :, None]
    value, g1, h1 = box(u[IXD], rows, wts, -vs, vs, vs)
    G[IXD] += g1
    H[eye + 6, eye + 6] += h1
    ws = cfg.workspace
    lo = torch.tensor(ws.lower, dtype=DTYPE)[:, None, None]
    hi = torch.tensor(ws.upper, dtype=DTYPE)[:, None, None]
    sl = layout.ineq["workspace"]
    rows = pad(rho[:, sl].reshape(b, D, 2, N - 1).permute(2, 1, 0, 3))
    wts = pad(w[sl].reshape(D, 2, N - 1).permute(1, 0, 2))[:, :, None]
    val, g1, h1 = box(u[IX], rows, wts, lo, hi, 0.5 * (hi - lo))
    value = value + val
    G[IX] += g1
    H[eye, eye] += h1
    return value + _conditioning(G, H, tr, u, rho, w, mu, out)


def _conditioning(
    G: Tensor,
    H: Tensor,
    tr: Transcription,
    u: Tensor,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
    out: dict[str, Tensor] | None = None,
) -> Tensor:
    """Conditioning rows ``(kappa - kappa_max)/kappa_max``, ``(kappa_min - kappa)/max(kappa_min, 1)``
    at periods ``1 … N-1``; ``kappa``'s derivatives (automatic differentiation of
    :meth:`~pkmpipe.machine.stewart.Stewart.condition_number`) only where a row is active."""
    lim = tr.config.limits
    b, N = u.shape[1:]
    X = u[IX, :, 1:].permute(1, 2, 0)  # (b, N-1, 6)
    kap = tr.machine.condition_number(X)
    if out is not None:
        out["kappa"] = kap
    sl = tr.layout().ineq["conditioning"]
    rho_k, w_k = rho[:, sl].reshape(b, 2, N - 1), w[sl].reshape(2, N - 1)
    s_hi, s_lo = lim.kappa_max, max(lim.kappa_min, 1.0)
    mu2 = mu[:, None]
    t1, a1 = _active(rho_k[:, 0], (kap - lim.kappa_max) / s_hi, mu2)
    t2, a2 = _active(rho_k[:, 1], (lim.kappa_min - kap) / s_lo, mu2)
    w1t, w2t = w_k[0] * t1, w_k[1] * t2
    value = (w1t * t1 + w2t * t2).sum(-1) * (0.5 / mu)
    dk = w1t / s_hi - w2t / s_lo
    ddk = mu2 * (w_k[0] * a1 / s_hi**2 + w_k[1] * a2 / s_lo**2)
    on = (dk != 0.0) | (ddk != 0.0)
    if bool(on.any()):
        ib, ik = on.nonzero(as_tuple=True)
        g, Hk = _kappa_derivatives(tr.machine, X[ib, ik])
        dka, ddka = dk[ib, ik], ddk[ib, ik]
        G[IX, ib, ik + 1] += dka * g.T
        Hadd = ddka[:, None, None] * g[:, :, None] * g[:, None, :] + dka[:, None, None] * Hk
        H[IX, IX, ib, ik + 1] += Hadd.permute(1, 2, 0)
    return value


def _kappa_derivatives(machine: Machine, X: Tensor) -> tuple[Tensor, Tensor]:
    """Gradient ``(n, 6)`` and Hessian ``(n, 6, 6)`` of ``kappa`` at poses ``X`` ``(n, 6)``."""
    with torch.enable_grad():
        Xr = X.detach().clone().requires_grad_(True)
        (g,) = torch.autograd.grad(machine.condition_number(Xr).sum(), Xr, create_graph=True)
        dirs = torch.eye(D, dtype=X.dtype)[:, None, :].expand(D, *X.shape)
        (Hk,) = torch.autograd.grad(g, Xr, grad_outputs=dirs, is_grads_batched=True)
    return g.detach(), Hk.permute(1, 2, 0).detach()


def _passages(
    G: Tensor,
    H: Tensor,
    tr: Transcription,
    u: Tensor,
    data: BatchData,
    rho: Tensor,
    sigma: Tensor,
    w: Tensor,
    mu: Tensor,
) -> Tensor:
    """Passage rows at their samples ``k_l`` (the first sample of period ``k_l``); returns their
    value."""
    idx = torch.tensor(tr.passage_indices)
    b = u.shape[1]
    diff = u[IX][:, :, idx] - data.passages.permute(2, 0, 1)  # (6, b, P)
    if tr.exact_passages:
        sg = sigma.reshape(b, -1, D).permute(2, 0, 1)
        value = (sg * diff + 0.5 * mu[:, None] * diff * diff).sum((0, 2))
        G[IX, :, idx] += sg + mu[:, None] * diff
        for k in range(D):
            H[k, k][:, idx] += mu[:, None]
        return value
    tol = tr.config.limits.tol_pass
    sl = tr.layout().ineq["passage"]
    rho_p, w_p = rho[:, sl], w[sl]
    tp, ap = _active(rho_p, ((diff * diff).sum(0) - tol * tol) / (2.0 * tol), mu[:, None])
    wt = w_p * tp
    value = (wt * tp).sum(-1) * (0.5 / mu)
    dx = diff / tol  # (6, b, P)
    G[IX, :, idx] += wt * dx
    c2 = w_p * ap * mu[:, None]
    outer = c2 * dx[:, None] * dx[None]
    for k in range(D):
        outer[k, k] += wt / tol
    H[IX, IX][:, :, :, idx] += outer
    return value


def _rows_values(
    tr: Transcription, u: Tensor, h: Tensor, out: dict[str, Tensor], data: BatchData
) -> Tensor:
    """The scaled inequalities ``(b, m_ineq)`` from the block's states ``u`` ``(18, b, N)``,
    forces and condition numbers (``out``), in the layout of
    :func:`pkmpipe.ocp.transcription.evaluate_periods` and by its formulas."""
    lim, ws = tr.config.limits, tr.config.workspace
    b = h.shape[0]
    bound = torch.tensor([lim.tau_max, lim.tau_min], dtype=DTYPE)[:, None, :]  # (2, 1, 6)
    tau = out["tau"].permute(2, 1, 3, 0)[:, :, None]  # (b, end, 1, N, 6)
    g_force = ((tau - bound) / bound).reshape(b, -1)
    vs = torch.tensor(lim.velocity_limits(tr.machine), dtype=DTYPE)
    signs = torch.tensor([1.0, -1.0], dtype=DTYPE)[:, None, None]
    Xdi = u[IXD, :, 1:].permute(1, 2, 0) / vs  # (b, N-1, 6)
    g_vel = (Xdi[:, None] * signs - 1.0).reshape(b, -1)
    hi, lo = torch.tensor(ws.upper, dtype=DTYPE), torch.tensor(ws.lower, dtype=DTYPE)
    half = 0.5 * (hi - lo)
    Xi = u[IX, :, 1:].permute(1, 2, 0)[:, :, None]  # (b, N-1, 1, 6)
    g_ws = ((Xi - torch.stack([hi, lo])) / torch.stack([half, -half])).permute(0, 3, 2, 1)
    kap = out["kappa"]
    g_kappa = torch.cat(
        [(kap - lim.kappa_max) / lim.kappa_max, (lim.kappa_min - kap) / max(lim.kappa_min, 1.0)],
        1,
    )
    g_time = (h.sum(-1, keepdim=True) - lim.T_max) / lim.T_max
    parts = [g_force, g_vel, g_ws.reshape(b, -1), g_kappa, g_time]
    if tr.n_passages and not tr.exact_passages:
        tol = lim.tol_pass
        diff = u[IX][:, :, list(tr.passage_indices)] - data.passages.permute(2, 0, 1)
        parts.append(((diff * diff).sum(0) - tol * tol) / (2.0 * tol))
    return torch.cat(parts, 1)


def _rows_jacobian(
    tr: Transcription, u: Tensor, h: Tensor, T: Tensor, data: BatchData, want: Tensor
) -> tuple[Tensor, Tensor]:
    """Jacobians ``(b, m_ineq, 19)`` of the inequality rows in their period's ``u_k`` and those
    periods ``(m_ineq,)``, in the layout of :func:`pkmpipe.ocp.transcription.evaluate_periods`;
    ``u`` ``(18, b, N)``, the forces' ``T`` ``(6, 18, 2, b, N)``."""
    lim, layout = tr.config.limits, tr.layout()
    b, N = h.shape
    Ju = h.new_zeros(b, layout.n_ineq, M)
    period = torch.zeros(layout.n_ineq, dtype=torch.long)
    ks = torch.arange(N)
    # forces (end, bound, k, leg): (tau - bound) / bound at the start u_k or the end state
    bound = torch.tensor([lim.tau_max, lim.tau_min], dtype=DTYPE)[:, None, :, None]  # (2,1,6,1)
    Jf = h.new_zeros(b, 2, 2, N, D, M)
    Jf[:, 0, :, :, :, :18] = T[:, :, 0].permute(2, 3, 0, 1)[:, None] / bound
    end = _pull_vector(T[:, :, 1].transpose(0, 1), h, [u[IX], u[IXD], u[IV]])  # (19, 6, b, N)
    Jf[:, 1] = end.permute(2, 3, 1, 0)[:, None] / bound
    sl = layout.ineq["force"]
    Ju[:, sl] = Jf.reshape(b, -1, M)
    period[sl] = ks[None, None, :, None].expand(2, 2, N, D).reshape(-1)
    after = ks[1:]  # rows at the first sample of periods 1 … N-1
    # velocity (bound, k, axis): ± Ẋ_a / v_a - 1
    vs = torch.tensor(lim.velocity_limits(tr.machine), dtype=DTYPE)
    sl = layout.ineq["velocity"]
    Jv = Ju[:, sl].view(b, 2, N - 1, D, M)
    for a in range(D):
        Jv[:, 0, :, a, 6 + a] = 1.0 / vs[a]
        Jv[:, 1, :, a, 6 + a] = -1.0 / vs[a]
    period[sl] = after[None, :, None].expand(2, N - 1, D).reshape(-1)
    # workspace (axis, bound, k): (X_a - hi) / half, (X_a - lo) / -half
    ws = tr.config.workspace
    half = 0.5 * (torch.tensor(ws.upper, dtype=DTYPE) - torch.tensor(ws.lower, dtype=DTYPE))
    sl = layout.ineq["workspace"]
    Jw = Ju[:, sl].view(b, D, 2, N - 1, M)
    for a in range(D):
        Jw[:, a, 0, :, a] = 1.0 / half[a]
        Jw[:, a, 1, :, a] = -1.0 / half[a]
    period[sl] = after[None, None, :].expand(D, 2, N - 1).reshape(-1)
    sl = layout.ineq["conditioning"]
    period[sl] = after.repeat(2)
    _conditioning_rows(tr, u, want[:, sl], Ju[:, sl])
    if tr.n_passages and not tr.exact_passages:
        # (|X - p|² - tol²) / (2 tol) at the first sample of period k_l
        idx = torch.tensor(tr.passage_indices)
        sl = layout.ineq["passage"]
        diff = u[IX][:, :, idx] - data.passages.permute(2, 0, 1)  # (6, b, P)
        Ju[:, sl, :6] = (diff / lim.tol_pass).permute(1, 2, 0)
        period[sl] = idx
    return Ju, period


def _conditioning_rows(tr: Transcription, u: Tensor, want: Tensor, Jk: Tensor) -> None:
    """Fill the conditioning rows' Jacobians ``Jk`` ``(b, 2 (N-1), 19)`` (upper rows, then lower)
    where ``want`` ``(b, 2 (N-1))`` asks: ``kappa``'s gradient (automatic differentiation of
    :meth:`~pkmpipe.machine.stewart.Stewart.condition_number`) over the rows' scales."""
    lim = tr.config.limits
    n1 = want.shape[1] // 2
    on = want[:, :n1] | want[:, n1:]
    if not bool(on.any()):
        return
    ib, ik = on.nonzero(as_tuple=True)
    X = u[IX, :, 1:].permute(1, 2, 0)[ib, ik]
    with torch.enable_grad():
        Xr = X.detach().clone().requires_grad_(True)
        (g,) = torch.autograd.grad(tr.machine.condition_number(Xr).sum(), Xr)
    Jk[ib, ik, :6] = g / lim.kappa_max
    Jk[ib, n1 + ik, :6] = -g / max(lim.kappa_min, 1.0)
