"""The final-state manifold ALD's iterates live on (SPEC §5, eqs. 25–26): the residual
``(X_N - X_T, Ẋ_N)`` and its Jacobian, the minimum-norm re-adjustment of ``v`` onto it, its
curvature, the least-squares multipliers and the free variables of the box."""

from __future__ import annotations

import torch

from pkmpipe.ald.lagrangian import rollout_curvature
from pkmpipe.ald.state import SolverState
from pkmpipe.ocp.projection import final_state_jacobian, minimum_norm_correction
from pkmpipe.ocp.transcription import DTYPE, BatchData, final_state

Tensor = torch.Tensor


class ManifoldMixin(SolverState):
    """The final state's residual, Jacobian, projection, curvature and multipliers."""

    def final_jacobian(self, z: Tensor, data: BatchData) -> tuple[Tensor, Tensor]:
        """Final-state residual ``(b, 2 d)`` and its Jacobian ``(b, 2 d, n)``.

        Closed form for the exact integrator without contact (``Ẋ_N = Ẋ_0 + Σ h_j v_j``,
        ``X_N = X_0 + T Ẋ_0 + Σ v_j (h_j (T - t_j) - h_j²/2)``), autodiff otherwise.
        """
        h, v = self.split(z)
        d = self.d
        if self.linear_final:
            return final_state_jacobian(h, v, data.X0, data.Xd0, data.goal)

        from torch.func import vjp, vmap  # the nonlinear rollouts only (imports torch._dynamo)

        def fs(z: Tensor) -> Tensor:
            h, v = self.split(z)
            return final_state(self.tr, h, v, data)

        c, pull = vjp(fs, z)  # type: ignore[misc]
        m = 2 * d
        eye = torch.eye(m, dtype=DTYPE)[:, None, :].expand(m, z.shape[0], m)
        A = vmap(lambda w: pull(w)[0])(eye).permute(1, 0, 2)
        return c, A

    def restore(self, z: Tensor, data: BatchData, free: Tensor) -> Tensor:
        """Re-adjust ``v`` (minimum norm, free components only) so the final state is met."""
        for _ in range(4):
            c, A = self.final_jacobian(z, data)
            if float(c.abs().max()) < 1e-13:
                break
            dv = minimum_norm_correction(c, A[:, :, self.N :], free[:, self.N :])
            z = torch.cat([z[:, : self.N], z[:, self.N :] + dv], 1)
            if self.linear_final:
                break  # linear in v: one correction is exact
        return z

    def final_curvature(self, z: Tensor, lam: Tensor) -> Tensor:
        """``Σ_i lam_i ∇²c_i`` of the final state ``c = (X_N - X_T, Ẋ_N)`` (exact rollout),
        ``(b, n, n)``: the curvature of the manifold the iterates move on."""
        h, v = self.split(z)
        b = z.shape[0]
        t = torch.cat([h.new_zeros(b, 1), torch.cumsum(h, 1)], 1)
        d = self.d
        lX = lam[:, None, 0:d].expand(b, self.N, d)  # the weight of X_N, seen from every j < N
        lXd = lam[:, None, d : 2 * d].expand(b, self.N, d)
        return rollout_curvature(h, v, lX, lXd, lX * (t[:, -1:] - t[:, :-1])[..., None])

    def optimality(self, z: Tensor, r: Tensor) -> Tensor:
        """``||P_box(z - r) - z||_inf`` over the variables that are not frozen, ``(b,)``."""
        fixed_box = (self.hi - self.lo) <= 0.0
        return ((torch.clamp(z - r, self.lo, self.hi) - z).abs() * (~fixed_box)).amax(-1)

    def free_mask(self, z: Tensor, g: Tensor, A: Tensor) -> tuple[Tensor, Tensor]:
        """Free variables (1.0) and the reduced gradient ``r = g + Aᵀ lambda`` on them."""
        lo, hi = self.lo, self.hi
        eps = 1e-10
        near_lo = z <= lo + eps
        near_hi = z >= hi - eps
        r = (
            g
            + (
                A.transpose(1, 2)
                @ self.multipliers(z, g, A, (~(near_lo | near_hi)).to(DTYPE))[..., None]
            )[..., 0]
        )
        binding = (near_lo & (r > 0)) | (near_hi & (r < 0)) | ((hi - lo) <= 0.0)
        free = (~binding).to(DTYPE)
        r = g + (A.transpose(1, 2) @ self.multipliers(z, g, A, free)[..., None])[..., 0]
        return free, r

    def multipliers(self, z: Tensor, g: Tensor, A: Tensor, free: Tensor | None = None) -> Tensor:
        """Least-squares multipliers of the final state on the free variables, ``(b, 2 d)``."""
        if free is None:
            free, _ = self.free_mask(z, g, A)
        Af, S = free_gram(A, free)
        return -torch.linalg.solve(S, (Af @ (g * free)[..., None]))[..., 0]


def free_gram(A: Tensor, free: Tensor) -> tuple[Tensor, Tensor]:
    """The final-state Jacobian on the free variables, ``Af`` ``(b, m, n)``, and its Gram
    matrix ``Af Afᵀ + 1e-14 I`` ``(b, m, m)`` (regularized: a row may have no free variable)."""
    Af = A * free[:, None, :]
    return Af, Af @ Af.transpose(1, 2) + 1e-14 * torch.eye(A.shape[1], dtype=A.dtype)
