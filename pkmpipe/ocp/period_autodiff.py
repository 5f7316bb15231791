"""Exact per-period derivatives of ALD's augmented Lagrangian by automatic differentiation.

The generic fallback of :mod:`pkmpipe.ocp.period_derivatives` for machines without closed-form
period derivatives: same contract, any machine (any task dimension ``d``). Every AL term but the
travel time depends on one period's local variables ``u_k = (X_k, Ẋ_k, v_k, h_k)`` (``m = 3 d + 1``
of them; the end state by the exact step), so ``L(U) = Σ_k L_k(u_k)`` and its Hessian in
``U = (u_0 … u_{N-1})`` is block-diagonal. Reverse mode gives the gradient; reverse-over-reverse
along the ``m`` directions "component ``j`` of every period at once" gives, for every period ``k``,
column ``j`` of its block (the blocks do not overlap, so nothing mixes): ``m`` Hessian-vector
products in one batched backward pass, whatever ``N`` and the batch.

The function is the one :func:`pkmpipe.ocp.transcription.evaluate_periods` and
:func:`pkmpipe.ocp.augmented_lagrangian.augmented_lagrangian` define: nothing is written twice.
"""

from __future__ import annotations

import torch

from pkmpipe.ocp.augmented_lagrangian import augmented_lagrangian, period_weights
from pkmpipe.ocp.integrators import step_exact
from pkmpipe.ocp.transcription import BatchData, Transcription, evaluate_periods

Tensor = torch.Tensor


def period_al_derivatives_autodiff(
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
    """Per-row value ``(b,)``, gradient ``(b, N, m)`` and Hessian ``(b, N, m, m)`` of the AL
    terms of every period in its local variables ``u_k = (X_k, Ẋ_k, v_k, h_k)``, ``m = 3 d + 1``.

    Parameters as :func:`pkmpipe.ocp.period_derivatives.period_al_derivatives`: ``Xk, Xdk, vk``
    ``(b, N, d)``, ``hk`` ``(b, N)``, multipliers ``rho`` ``(b, m_ineq)``, ``sigma``
    ``(b, m_eq)``, penalties ``mu`` ``(b,)``, row weights ``weights`` ``(m_ineq,)`` with the
    travel-time row masked out (:class:`ValueError` otherwise: it couples all periods).
    """
    if tr.machine.decoupled_contact:
        raise NotImplementedError(
            "per-period derivatives need the exact step (no C_dec f_c term in the dynamics)"
        )
    w = period_weights(tr, weights)
    d = Xk.shape[-1]
    m = 3 * d + 1
    U = torch.cat([Xk, Xdk, vk, hk[..., None]], -1).detach()
    rho, sigma, mu = rho.detach(), sigma.detach(), mu.detach()

    def value(U: Tensor) -> Tensor:
        X, Xd, v, h = U[..., :d], U[..., d : 2 * d], U[..., 2 * d : 3 * d], U[..., 3 * d]
        X1, Xd1 = step_exact(X, Xd, v, h)
        ev = evaluate_periods(tr, X, Xd, X1, Xd1, h, v, data)
        return augmented_lagrangian(ev, rho, sigma, mu, w)

    directions = torch.eye(m, dtype=U.dtype)[:, None, None, :].expand(m, *U.shape)
    with torch.enable_grad():
        Ur = U.clone().requires_grad_(True)
        f = value(Ur)
        (G,) = torch.autograd.grad(f.sum(), Ur, create_graph=True)
        # m Hessian-vector products at once (vmapped backward): [j, b, k, i] = H_k[i, j]
        (HE,) = torch.autograd.grad(G, Ur, grad_outputs=directions, is_grads_batched=True)
    return f.detach(), G.detach(), HE.permute(1, 2, 3, 0).contiguous()
