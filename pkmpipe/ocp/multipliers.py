"""Least-squares KKT multipliers at a given point (what a warm-started ALD starts its dual
iterates from).

At a point ``z = (h, v)`` near a local optimum, the multipliers ``rho >= 0`` of the scaled
inequalities ``g(z) <= 0`` (SPEC §5) are estimated on the constraints that are nearly active
(``g > -near``): with ``G`` their Jacobian, ``A`` the final-state Jacobian and ``F`` the
variables not on a bound (a variable on its bound has a multiplier of its own),

    rho = argmin_{rho >= 0} || P_F (∇f + Gᵀ rho) ||²,

``P_F`` the orthogonal projector onto the null space of ``A`` restricted to ``F`` (the
final-state multipliers eliminated). A non-negative least-squares problem per move, of the size
of its near-active set (scipy's NNLS). The derivatives come from reverse-mode automatic
differentiation of the transcription (:func:`~pkmpipe.ocp.transcription.evaluate`): one pass
for the cost and one per near-active constraint, every move of the batch at once.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import nnls

from pkmpipe.ocp.projection import final_state_jacobian
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription, evaluate

#: Constraints with a scaled value above ``-NEAR_ACTIVE`` enter the estimate.
NEAR_ACTIVE = 2e-2
#: Slack within which a variable counts as on its bound (s, m/s²).
ON_BOUND = 1e-10


def kkt_multipliers(
    tr: Transcription, z: torch.Tensor, data: BatchData, near: float = NEAR_ACTIVE
) -> torch.Tensor:
    """Multiplier estimates ``rho`` ``(B, m_ineq)`` (zero off the near-active set) at the
    points ``z`` ``(B, N + N n)`` of a batch (torch tensors, ``data`` as the solver's)."""
    N = tr.N
    B = z.shape[0]
    n_task = data.X0.shape[1]
    with torch.enable_grad():
        zz = z.detach().clone().requires_grad_(True)
        h, v = zz[:, :N], zz[:, N:].reshape(B, N, n_task)
        ev = evaluate(tr, h, v, data)
        near_mask = (ev.g > -near).detach()
        counts = near_mask.sum(1)
        k_max = int(counts.max()) if B else 0
        (grad_t,) = torch.autograd.grad(ev.cost.sum(), zz, retain_graph=k_max > 0)
        # rows are independent: the j-th near-active constraint of every row in one backward pass
        order = torch.argsort((~near_mask).to(torch.int8), dim=1, stable=True)[:, :k_max]
        G = np.zeros((B, k_max, zz.shape[1]))
        for j in range(k_max):
            sel = ev.g.gather(1, order[:, j : j + 1])[:, 0] * (counts > j)
            (gj,) = torch.autograd.grad(sel.sum(), zz, retain_graph=j + 1 < k_max)
            G[:, j] = gj.numpy()
    with torch.no_grad():
        _, A = final_state_jacobian(h.detach(), v.detach(), data.X0, data.Xd0, data.goal)
    grad = grad_t.numpy()
    (hlo, hhi), (vlo, vhi) = tr.bounds()
    lo = np.concatenate([np.full(N, hlo), np.tile(np.asarray(vlo), N)])
    hi = np.concatenate([np.full(N, hhi), np.tile(np.asarray(vhi), N)])
    zn, An, idx_all = z.numpy(), A.numpy(), order.numpy()
    rho = np.zeros((B, ev.g.shape[1]))
    for b in range(B):
        k = int(counts[b])
        if k == 0:
            continue
        idx = idx_all[b, :k]
        free = (zn[b] > lo + ON_BOUND) & (zn[b] < hi - ON_BOUND)
        Af = An[b][:, free]
        # orthonormal basis of the null space of Af: the directions that keep the final state
        _, sv, Vt = np.linalg.svd(Af, full_matrices=True)
        rank = int(np.sum(sv > 1e-12 * max(sv.max(initial=0.0), 1.0)))
        Z = Vt[rank:].T  # (n_free, n_free - rank)
        if Z.shape[1] == 0:
            continue
        M = Z.T @ G[b, :k][:, free].T  # (n_free - rank, k)
        r = -(Z.T @ grad[b][free])
        rho[b, idx] = nnls(M, r)[0]
    return torch.as_tensor(rho, dtype=DTYPE)
