"""Closed-form value, gradient and Hessian of ALD's per-period AL terms on the Gough–Stewart
platform: its fast path (:meth:`pkmpipe.machine.stewart.Stewart.period_derivatives`), the contract
of :func:`pkmpipe.ocp.period_autodiff.period_al_derivatives_autodiff` (which it matches to
round-off, tests) without automatic differentiation but for ``kappa`` at the samples where a
conditioning row is active (usually none).

Every AL term is a function of one period's ``u_k = (X_k, Ẋ_k, v_k, h_k)`` (``m = 3 d + 1 = 19``):

- the energy cost and the force rows, ``Phi(tau_k^-, tau_k^+, h_k)`` with the forces at both ends
  of the period (:func:`pkmpipe.ocp.period_terms.force_terms`;
  :func:`pkmpipe.machine.stewart_derivatives.inverse_dynamics_derivatives` gives ``∂tau/∂z`` and
  ``Σ_i (∂Phi/∂tau_i) ∇²tau_i`` at ``z = (X, Ẋ, v)``); the end state
  ``step_exact(X_k, Ẋ_k, v_k, h_k)`` is chained in closed form;
- the conditioning rows (:func:`pkmpipe.ocp.period_terms.conditioning_terms` of ``kappa``);
- the kinetic-energy quadrature, the travel-time cost, the velocity, workspace and passage rows,
  as on every machine (:mod:`pkmpipe.ocp.period_terms`).

Layout: small axes lead (gradient ``(m, b, N)``, Hessian ``(m, m, b, N)``, both triangles, in a
:class:`~pkmpipe.ocp.period_terms.PeriodBlock`) so
that every operation runs on contiguous ``(b, N)`` blocks. The rows of ``g`` and ``s`` are those
of :func:`pkmpipe.ocp.transcription.evaluate_periods`, in its layout.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from pkmpipe.machine.base import Machine
from pkmpipe.machine.stewart import Stewart
from pkmpipe.machine.stewart_derivatives import inverse_dynamics_derivatives, mtm
from pkmpipe.ocp import period_terms as terms
from pkmpipe.ocp.augmented_lagrangian import RowJacobians, period_weights
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription

Tensor = torch.Tensor
D = 6
IX, IXD, IV, IH = slice(0, 6), slice(6, 12), slice(12, 18), 18
M = 3 * D + 1


def _check(tr: Transcription) -> None:
    """The batch's problem is one these closed forms cover: the Stewart platform's, without
    the signed conditioning row."""
    if not isinstance(tr.machine, Stewart):
        raise TypeError(
            f"these closed-form period derivatives are the Stewart platform's; machine.kind = "
            f"{tr.machine.kind}: use pkmpipe.ocp.period_autodiff"
        )
    if tr.signed_conditioning:
        raise NotImplementedError("the signed conditioning row is not covered")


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
    _check(tr)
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
    _check(tr)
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
    acc = terms.PeriodBlock(terms.Slots.natural(D), b, N, hk, upper=False)
    u = torch.cat([Xk, Xdk, vk], -1).permute(2, 0, 1).contiguous()  # (18, b, N)
    h = hk.contiguous()
    value = -(w * rho * rho).sum(-1) * (0.5 / mu)
    value = value + _forces(acc.G, acc.H, tr, u, h, rho, w, mu, out)
    value = value + terms.kinetic_and_time(acc, tr, u, h)
    value = value + terms.box_rows(acc, tr, u, rho, w, mu)
    value = value + _conditioning(acc, tr, u, rho, w, mu, out)
    if tr.n_passages:
        value = value + terms.passages(acc, tr, Xk, data, rho, sigma, w, mu)
    G, H = acc.result()
    return value, G, H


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
    b, N = h.shape
    X, Xd, v = u[IX], u[IXD], u[IV]
    X1 = X + h * Xd + 0.5 * h * h * v
    Xd1 = Xd + h * v
    parts: list[terms.ForceTerms] = []

    def outer(tau: Tensor) -> Tensor:
        # tau (I, E·b·N) -> (E, I, b, N), the layout of force_terms
        ft = terms.force_terms(
            tr, tau.reshape(D, 2, b, N).transpose(0, 1).contiguous(), h, rho, w, mu
        )
        parts.append(ft)
        return ft.alpha.transpose(0, 1).reshape(D, -1)

    Xe, Xde, ve = (torch.stack([a, a1], 1).reshape(D, -1) for a, a1 in ((X, X1), (Xd, Xd1), (v, v)))
    machine = tr.machine
    assert isinstance(machine, Stewart)
    r = inverse_dynamics_derivatives(machine, Xe, Xde, ve, outer)
    (ft,) = parts
    alpha, beta, gamma = (t.transpose(0, 1) for t in (ft.alpha, ft.beta, ft.gamma))  # (I, E, b, N)
    T = r.T.reshape(D, 18, 2, b, N)
    if out is not None:
        out["T"], out["tau"] = T, r.tau.reshape(D, 2, b, N)
    Gz = mtm(alpha[:, None], T)[0]  # (18, E, b, N)
    Kz = mtm(gamma[:, None], T)[0]
    bT = (beta[:, None] * T).reshape(D, 18, -1)
    Hz = (r.H + mtm(bT, r.T)).reshape(18, 18, 2, b, N)
    G[IH] += ft.dh
    # start of the period: z = u[0:18]
    G[:18] += Gz[:, 0]
    H[:18, :18] += Hz[:, :, 0]
    H[:18, IH] += Kz[:, 0]
    H[IH, :18] += Kz[:, 0]
    _end_state(G, H, Gz[:, 1], Hz[:, :, 1], Kz[:, 1], h, [X, Xd, v])
    return ft.value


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


def _conditioning(
    acc: terms.PeriodBlock,
    tr: Transcription,
    u: Tensor,
    rho: Tensor,
    w: Tensor,
    mu: Tensor,
    out: dict[str, Tensor] | None = None,
) -> Tensor:
    """Conditioning rows at periods ``1 … N-1``
    (:func:`~pkmpipe.ocp.period_terms.conditioning_terms`); ``kappa``'s derivatives (automatic
    differentiation of :meth:`~pkmpipe.machine.stewart.Stewart.condition_number`) only where a
    row is active."""
    X = u[IX, :, 1:].permute(1, 2, 0)  # (b, N-1, 6)
    kap = tr.machine.condition_number(X)
    if out is not None:
        out["kappa"] = kap
    # period 0 has no conditioning rows: a zero in its place, with zero weights
    value, dk, ddk = terms.conditioning_terms(tr, torch.nn.functional.pad(kap, (1, 0)), rho, w, mu)
    on = (dk != 0.0) | (ddk != 0.0)
    if bool(on.any()):
        ib, ik = on.nonzero(as_tuple=True)
        g, Hk = _kappa_derivatives(tr.machine, X[ib, ik - 1])
        dka, ddka = dk[ib, ik], ddk[ib, ik]
        acc.G[IX, ib, ik] += dka * g.T
        Hadd = ddka[:, None, None] * g[:, :, None] * g[:, None, :] + dka[:, None, None] * Hk
        acc.H[IX, IX, ib, ik] += Hadd.permute(1, 2, 0)
    return value


def _kappa_derivatives(machine: Machine, X: Tensor) -> tuple[Tensor, Tensor]:
    """Gradient ``(n, 6)`` and Hessian ``(n, 6, 6)`` of ``kappa`` at poses ``X`` ``(n, 6)``."""
    with torch.enable_grad():
        Xr = X.detach().clone().requires_grad_(True)
        (g,) = torch.autograd.grad(machine.condition_number(Xr).sum(), Xr, create_graph=True)
        dirs = torch.eye(D, dtype=X.dtype)[:, None, :].expand(D, *X.shape)
        (Hk,) = torch.autograd.grad(g, Xr, grad_outputs=dirs, is_grads_batched=True)
    return g.detach(), Hk.permute(1, 2, 0).detach()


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
