"""The augmented Lagrangian of a batch and its exact derivatives in ``z = (h, v)``.

Every AL term but the travel time depends on one period's local variables
``u_k = (X_k, Ẋ_k, v_k, h_k)``: the machine's closed-form per-period block
(:meth:`~pkmpipe.machine.base.Machine.period_derivatives`) or its automatic differentiation
(:mod:`pkmpipe.ocp.period_autodiff`), chained through the exact rollout in closed form, with the
travel-time penalty added analytically.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from pkmpipe.ald.kinks import Kinks, kink_mask, near_kinks
from pkmpipe.ald.state import ALParams, SolverState
from pkmpipe.ocp.augmented_lagrangian import RowJacobians, augmented_lagrangian
from pkmpipe.ocp.transcription import DTYPE, Evaluation, rollout

Tensor = torch.Tensor


class LagrangianMixin(SolverState):
    """Value, gradient and Hessian of the augmented Lagrangian."""

    def al_value(self, z: Tensor, prm: ALParams) -> Tensor:
        """Augmented Lagrangian per row, ``(b,)``."""
        return self.al_of(self.evaluate(z, prm.data), prm)

    def al_of(self, ev: Evaluation, prm: ALParams, weights: Tensor | None = None) -> Tensor:
        """``cost + Psi(sigma, s) + Phi(rho, g)`` per row; ``weights`` ``(m,)`` masks terms of ``g``."""
        return augmented_lagrangian(ev, prm.rho, prm.sigma, prm.mu, weights)

    def exact_derivatives(self, z: Tensor, prm: ALParams) -> tuple[Tensor, Tensor, Tensor]:
        """AL value ``(b,)``, exact gradient ``(b, n)`` and exact Hessian ``(b, n, n)``.

        Every AL term but the travel time depends on one period's local variables
        ``u_k = (X_k, Ẋ_k, v_k, h_k)`` (``m = 3 d + 1`` of them), so the Hessian in ``u`` is
        block-diagonal; its ``m × m`` blocks come from :attr:`period_derivatives`. The chain rule
        through the exact rollout (``Ẋ_k = Ẋ_0 + Σ_{j<k} h_j v_j``,
        ``X_k = X_0 + t_k Ẋ_0 + Σ_{j<k} v_j (h_j (t_k - t_j) - h_j²/2)``) adds its first- and
        second-order terms in closed form; the travel-time penalty is added analytically.
        """
        f, g, H, _, _ = self._derivatives(z, prm, None)
        return f, g, H

    def derivatives_and_kinks(
        self, z: Tensor, prm: ALParams, band: float
    ) -> tuple[Tensor, Tensor, Tensor, Kinks | None]:
        """:meth:`exact_derivatives` and the kinks within ``band`` (:mod:`pkmpipe.ald.kinks`;
        none for ``band <= 0``). Their gradients come from the inequality rows' Jacobians in
        ``u_k`` of the machine's closed-form block (:attr:`period_row_derivatives`), chained to
        ``z`` like the block's gradient; without one, by reverse mode (:func:`near_kinks`)."""
        if band <= 0.0:
            return (*self.exact_derivatives(z, prm), None)
        if self.period_row_derivatives is None:
            return (*self.exact_derivatives(z, prm), near_kinks(self, z, prm, band))

        def select(gz: Tensor) -> Tensor:
            return kink_mask(gz, prm, band)[1]

        f, g, H, J, rows = self._derivatives(z, prm, select)
        assert rows is not None
        t, mask = kink_mask(rows.g, prm, band)
        if not bool(mask.any()):
            return f, g, H, None
        Ju, period = rows.Ju, rows.period
        r, i = torch.nonzero(mask, as_tuple=True)
        a = torch.zeros((*t.shape, z.shape[1]), dtype=DTYPE)
        a[r, i] = torch.einsum("km,kmn->kn", Ju[r, i], J[r, period[i]])
        a[:, self.time_col, : self.N] += 1.0 / self.tr.config.limits.T_max
        a[~mask] = 0.0
        return f, g, H, Kinks(mask, t, a, prm.mu)

    def _derivatives(
        self, z: Tensor, prm: ALParams, select: Callable[[Tensor], Tensor] | None
    ) -> tuple[Tensor, Tensor, Tensor, Tensor, RowJacobians | None]:
        """:meth:`exact_derivatives`, the Jacobian ``J`` ``(b, N, m, n)`` of every ``u_k`` in
        ``z`` and, with ``select`` (the rows asked for, from their values), the inequality rows
        (:attr:`period_row_derivatives`)."""
        tr, N, n, d = self.tr, self.N, self.n, self.d
        m = 3 * d + 1
        data = prm.data
        h, v = self.split(z)
        b = z.shape[0]
        X, Xd = rollout(tr, h, v, data)
        args = (tr, X[:, :-1], Xd[:, :-1], v, h, data, prm.rho, prm.sigma, prm.mu)
        rows = None
        if select is None:
            f, Gu, Hu = self.period_derivatives(*args, self.period_weights)
        else:
            assert self.period_row_derivatives is not None
            f, Gu, Hu, rows = self.period_row_derivatives(*args, self.period_weights, select)
        with torch.no_grad():
            # travel-time penalty: Phi(rho_T, (Σh - T_max) / T_max)
            T_max = tr.config.limits.T_max
            gT = (h.sum(-1) - T_max) / T_max
            rhoT = prm.rho[:, self.time_col]
            tT = torch.clamp(rhoT + prm.mu * gT, min=0.0)
            f = f + (tT * tT - rhoT * rhoT) / (2.0 * prm.mu)

            # Jacobian of u_k with respect to z = (h, v)
            t = torch.cat([h.new_zeros(b, 1), torch.cumsum(h, 1)], 1)[:, :N]  # t_k, (b, N)
            lower = torch.tril(torch.ones(N, N, dtype=DTYPE), -1)  # [k, j] = 1 if j < k
            dt = (t[:, :, None] - t[:, None, :]) * lower  # t_k - t_j for j < k
            Xdk = Xd[:, :-1]
            J = h.new_zeros(b, N, m, n)
            # ∂X_k/∂h_j = Ẋ_j + v_j (t_k - t_j);  ∂Ẋ_k/∂h_j = v_j   (j < k)
            J[:, :, 0:d, :N] = (
                (Xdk[:, None] + v[:, None] * dt[..., None]) * lower[..., None]
            ).permute(0, 1, 3, 2)
            J[:, :, d : 2 * d, :N] = (v[:, None] * lower[None, :, :, None]).permute(0, 1, 3, 2)
            # ∂X_k/∂v_j = h_j (t_k - t_j) - h_j²/2;  ∂Ẋ_k/∂v_j = h_j   (j < k), per axis
            cj = (h[:, None] * dt - 0.5 * (h * h)[:, None]) * lower
            hj = h[:, None] * lower
            for a in range(d):
                J[:, :, a, N + a :: d] = cj
                J[:, :, d + a, N + a :: d] = hj
            idx = torch.arange(N)
            for a in range(d):
                J[:, idx, 2 * d + a, N + d * idx + a] = 1.0
            J[:, idx, 3 * d, idx] = 1.0
            Jf = J.reshape(b, N * m, n)
            g = (Gu.reshape(b, 1, N * m) @ Jf)[:, 0]
            g[:, :N] += (tT / T_max)[:, None]
            H = Jf.transpose(1, 2) @ torch.einsum("bkij,bkjn->bkin", Hu, J).reshape(b, N * m, n)
            # second-order terms of the rollout, weighted by ∂L/∂X_k and ∂L/∂Ẋ_k
            lX, lXd = Gu[..., 0:d], Gu[..., d : 2 * d]
            Lam = _after(lX)  # Σ_{k>j} λX_k
            Gam = _after(lXd)
            Psi = _after(lX * t[..., None]) - t[..., None] * Lam  # Σ_{k>j} λX_k (t_k - t_j)
            H = H + rollout_curvature(h, v, Lam, Gam, Psi)
            H[:, :N, :N] += (prm.mu * (tT > 0)).reshape(b, 1, 1) / T_max**2
        return f, g, H, J, rows

    def value_and_grad(self, z: Tensor, prm: ALParams) -> tuple[Tensor, Tensor]:
        """AL value ``(b,)`` and its exact gradient ``(b, n)`` (reverse-mode autodiff)."""
        with torch.enable_grad():
            zz = z.detach().requires_grad_(True)
            f = self.al_value(zz, prm)
            (g,) = torch.autograd.grad(f.sum(), zz)
        return f.detach(), g


def _after(x: Tensor) -> Tensor:
    """``y_j = Σ_{k>j} x_k`` along axis 1 (a reverse cumulative sum that excludes ``x_j``)."""
    return torch.flip(torch.cumsum(torch.flip(x, [1]), 1), [1]) - x


def rollout_curvature(h: Tensor, v: Tensor, Lam: Tensor, Gam: Tensor, Psi: Tensor) -> Tensor:
    """Second-order terms of the exact rollout, ``Σ_k λX_k ∇²X_k + λẊ_k ∇²Ẋ_k``, ``(b, n, n)``.

    Weights summed over the samples after ``j`` (each ``(b, N, d)``): ``Lam_j = Σ_{k>j} λX_k``,
    ``Gam_j = Σ_{k>j} λẊ_k``, ``Psi_j = Σ_{k>j} λX_k (t_k - t_j)``. From
    ``∂²X_k/∂h_i∂h_l = v_min(i,l)``, ``∂²X_k/∂h_i∂v_j = t_k - t_j`` (i = j), ``h_j`` (j < i),
    and ``∂²Ẋ_k/∂h_j∂v_j = 1`` (all for indices below k).
    """
    b, N = h.shape
    d = v.shape[-1]
    out = h.new_zeros(b, (1 + d) * N, (1 + d) * N)
    P = torch.einsum("bia,bla->bil", v, Lam)  # v_i · Λ_l
    out[:, :N, :N] = torch.triu(P) + torch.triu(P, 1).transpose(1, 2)
    lower = torch.tril(torch.ones(N, N, dtype=h.dtype), -1)  # [i, j] = 1 if j < i
    # ∂²/∂h_i∂v_{j,a}: i == j: Ψ_j + Γ_j;  j < i: h_j Λ_i;  i < j: 0
    Q = (h[:, None, :, None] * Lam[:, :, None, :]) * lower[None, :, :, None]  # [b, i, j, a]
    Q = Q + torch.diag_embed((Psi + Gam).transpose(1, 2)).permute(0, 2, 3, 1)
    Hhv = Q.reshape(b, N, d * N)
    out[:, :N, N:] = Hhv
    out[:, N:, :N] = Hhv.transpose(1, 2)
    return out
