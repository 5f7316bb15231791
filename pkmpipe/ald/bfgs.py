"""ALD's fallback inner loop for the nonlinear rollouts (rk4/abm4 with task contact): a
projected quasi-Newton (BFGS) method with an Armijo search and re-adjustment onto the final
state."""

from __future__ import annotations

import numpy as np
import torch

from pkmpipe.ald.lagrangian import LagrangianMixin
from pkmpipe.ald.manifold import ManifoldMixin
from pkmpipe.ald.state import STEP_TOL, ALParams
from pkmpipe.ocp.transcription import DTYPE

Tensor = torch.Tensor


def bfgs_update(Hinv: Tensor, s: Tensor, y: Tensor) -> Tensor:
    """Inverse BFGS update per row, skipped where the curvature ``sᵀy`` is not positive.

    A fresh (identity) matrix is first scaled by ``sᵀy / yᵀy`` (Shanno–Phua).
    """
    sy = (s * y).sum(-1)
    yy = (y * y).sum(-1)
    ok = sy > 1e-12 * torch.sqrt((s * s).sum(-1) * yy).clamp(min=1e-300)
    n = Hinv.shape[-1]
    eye = torch.eye(n, dtype=Hinv.dtype)
    fresh = (Hinv - eye).abs().amax((-1, -2)) == 0.0
    scale = torch.where(fresh & ok, sy / yy.clamp(min=1e-300), torch.ones_like(sy))
    H = Hinv * scale[:, None, None]
    rho = torch.where(ok, 1.0 / sy.clamp(min=1e-300), torch.zeros_like(sy))
    Hy = (H @ y[..., None])[..., 0]
    yHy = (y * Hy).sum(-1)
    upd = (
        H
        - rho[:, None, None] * (Hy[:, :, None] * s[:, None, :] + s[:, :, None] * Hy[:, None, :])
        + (rho * rho * yHy + rho)[:, None, None] * (s[:, :, None] * s[:, None, :])
    )
    return torch.where(ok[:, None, None], upd, Hinv)


class BFGSMixin(LagrangianMixin, ManifoldMixin):
    """The BFGS inner loop."""

    def inner(
        self, z: Tensor, Hinv: Tensor, prm: ALParams, omega: np.ndarray, max_iter: int
    ) -> tuple[Tensor, Tensor, np.ndarray, np.ndarray]:
        """Minimize the AL over the box with the final state held (projected quasi-Newton).

        ``Hinv`` ``(b, n, n)`` is each row's inverse-Hessian approximation (BFGS), kept across
        outer iterations. Returns ``(z, Hinv, iterations, chi)``, ``chi`` the optimality measure.
        """
        b = z.shape[0]
        iters = np.zeros(b, dtype=int)
        chi = np.full(b, np.inf)
        active = np.ones(b, dtype=bool)
        z, Hinv = z.clone(), Hinv.clone()
        prev: tuple[Tensor, Tensor, Tensor] | None = None  # (z, g, A) of the rows before the step
        prev_rows = np.zeros(0, dtype=int)
        for _ in range(max_iter + 1):
            rows = np.flatnonzero(active)
            if rows.size == 0:
                break
            r_t = torch.as_tensor(rows)
            zr, pr = z[r_t], prm.index(r_t)
            f, g = self.value_and_grad(zr, pr)
            _, A = self.final_jacobian(zr, pr.data)
            lam = self.multipliers(zr, g, A)
            if prev is not None:
                # BFGS update with the change of the Lagrangian gradient (final state included)
                keep = torch.as_tensor(np.isin(prev_rows, rows))
                pz, pg, pA = prev[0][keep], prev[1][keep], prev[2][keep]
                sv = zr - pz
                yv = (g - pg) + ((A - pA).transpose(1, 2) @ lam[..., None])[..., 0]
                Hinv[r_t] = bfgs_update(Hinv[r_t], sv, yv)
            with torch.no_grad():
                d, chi_r, free = self.direction(zr, g, A, Hinv[r_t])
            chi[rows] = chi_r.numpy()
            stop = (chi_r.numpy() <= omega[rows]) | (iters[rows] >= max_iter)
            go = ~stop
            active[rows[stop]] = False
            if not go.any():
                break
            sel = torch.as_tensor(np.flatnonzero(go))
            z_new, moved = self.line_search(
                zr[sel], d[sel], f[sel], g[sel], free[sel], pr.index(sel)
            )
            prev = (zr[sel], g[sel], A[sel])
            prev_rows = rows[go]
            z[r_t[sel]] = z_new
            iters[rows[go]] += 1
            stuck = ~moved.numpy()
            active[rows[go][stuck]] = False
        return z, Hinv, iters, chi

    def direction(
        self, z: Tensor, g: Tensor, A: Tensor, Hinv: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Quasi-Newton direction on the free variables in the null space of the final-state
        Jacobian (eqs. 25–26 with the metric ``Hinv``), the optimality measure
        ``||P_box(z - r) - z||_inf`` and the free mask."""
        free, r = self.free_mask(z, g, A)
        chi = self.optimality(z, r)
        Hf = Hinv * free[:, :, None] * free[:, None, :]
        Af = A * free[:, None, :]
        HA = Hf @ Af.transpose(1, 2)  # (b, n, 2 d)
        S = Af @ HA + 1e-14 * torch.eye(A.shape[1], dtype=DTYPE)
        Hg = (Hf @ (g * free)[..., None])[..., 0]
        lam = -torch.linalg.solve(S, (Af @ Hg[..., None]))[..., 0]
        d = -(Hg + (HA @ lam[..., None])[..., 0])
        return d * free, chi, free

    def line_search(
        self,
        z: Tensor,
        d: Tensor,
        f: Tensor,
        g: Tensor,
        free: Tensor,
        prm: ALParams,
    ) -> tuple[Tensor, Tensor]:
        """Projected Armijo search with re-adjustment of the final state; ``(z_new, moved)``."""
        b = z.shape[0]
        alpha = torch.ones(b, dtype=DTYPE)
        accepted = torch.zeros(b, dtype=torch.bool)
        z_out = z.clone()
        for _ in range(40):
            todo = ~accepted
            if not bool(todo.any()):
                break
            idx = torch.nonzero(todo)[:, 0]
            zt = torch.clamp(z[idx] + alpha[idx, None] * d[idx], self.lo, self.hi)
            pi = prm.index(idx)
            zt = self.restore(zt, pi.data, free[idx])
            with torch.no_grad():
                ft = self.al_value(zt, pi)
            dec = (g[idx] * (zt - z[idx])).sum(-1)
            ok = (ft <= f[idx] + 1e-4 * torch.minimum(dec, torch.zeros_like(dec))) & torch.isfinite(
                ft
            )
            tiny = (zt - z[idx]).abs().amax(-1) <= STEP_TOL
            take = ok | tiny
            z_out[idx[take]] = zt[take]
            accepted[idx[take]] = True
            alpha[idx[~take]] *= 0.5
        moved = accepted & ((z_out - z).abs().amax(-1) > STEP_TOL)
        return z_out, moved
