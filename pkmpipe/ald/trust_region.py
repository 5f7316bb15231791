"""ALD's inner loop: a projected trust-region Newton method with exact Hessians.

The subproblem is solved exactly (Moré–Sorensen) in the eigenbasis of the Hessian reduced to
the null space of the final state and of the fixed variables (:class:`ReducedModel`); a
variable the step would push out of the box is pinned on its bound and the step re-solved on
the others (:func:`pinned_step`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pkmpipe.ald.kinks import KINK_ROUNDS, Kinks, near_kinks
from pkmpipe.ald.lagrangian import LagrangianMixin
from pkmpipe.ald.manifold import ManifoldMixin, free_gram
from pkmpipe.ald.state import STEP_TOL, Duals
from pkmpipe.ocp.transcription import DTYPE

Tensor = torch.Tensor

#: Rounds of pinning the variables a trust-region step pushes out of the box.
PIN_ROUNDS = 3
#: Largest trust radius (2-norm of a step in s and m/s²).
MAX_RADIUS = 1.0
#: Smallest trust radius a subproblem starts from.
MIN_START_RADIUS = 1e-2


def scaled_model(
    g: Tensor, H: Tensor, A: Tensor, D: Tensor | None
) -> tuple[Tensor, Tensor, Tensor]:
    """The quadratic model ``gᵀd + ½ dᵀHd``, ``A d = 0`` in the variables ``d̃ = D d``
    (``D`` ``(b, n)`` positive, ``None`` for none): ``(g / D, H / (D Dᵀ), A / D)``. A step of
    length ``r`` there is a step in the ellipsoid ``|D d|_2 <= r``."""
    if D is None:
        return g, H, A
    return g / D, H / (D[:, :, None] * D[:, None, :]), A / D[:, None, :]


def pinned_step(
    g: Tensor, H: Tensor, A: Tensor, free: Tensor, radius: Tensor, pin: Tensor
) -> Tensor:
    """Trust-region step with the fixed variables moved by ``pin`` (zero where free):
    ``argmin gᵀd + ½ dᵀHd`` s.t. ``A d = 0``, ``d_fixed = pin_fixed``, ``|d|_2 <= radius``, up to
    the radius left by ``d0``, the minimum-norm displacement of the free variables that keeps
    ``A d0 = 0`` (``d0`` is orthogonal to the null space the rest of the step lives in)."""
    Af, S = free_gram(A, free)
    d0 = pin - (Af.transpose(1, 2) @ torch.linalg.solve(S, A @ pin[..., None]))[..., 0]
    left = torch.sqrt(torch.clamp(radius**2 - (d0 * d0).sum(-1), min=0.0)).clamp(min=1e-300)
    g0 = g + (H @ d0[..., None])[..., 0]
    return d0 + ReducedModel.of(g0, H, A, free).step(left)


@dataclass
class ReducedModel:
    """The quadratic model ``gᵀd + ½ dᵀHd`` on the null space of ``A`` and of the fixed
    variables, diagonalized: ``P`` ``(b, n, n)`` the orthogonal projector onto that space
    (eqs. 25–26), ``lam`` ``(b, n)`` and ``Q`` ``(b, n, n)`` the eigenpairs of ``P H P``
    (the complement gets a large eigenvalue and no gradient, so it never moves), ``gam``
    ``(b, n)`` the projected gradient in the eigenbasis."""

    P: Tensor
    lam: Tensor
    Q: Tensor
    gam: Tensor

    @classmethod
    def of(cls, g: Tensor, H: Tensor, A: Tensor, free: Tensor) -> ReducedModel:
        n = g.shape[1]
        Af, S = free_gram(A, free)
        P = torch.diag_embed(free) - Af.transpose(1, 2) @ torch.linalg.solve(S, Af)
        Hr = P @ H @ P
        big = 10.0 * (Hr.abs().amax((-1, -2)) + 1.0)
        Hr = Hr + big[:, None, None] * (torch.eye(n, dtype=g.dtype) - P)
        Hr = 0.5 * (Hr + Hr.transpose(1, 2))
        lam, Q = torch.linalg.eigh(Hr)
        gam = (Q.transpose(1, 2) @ (P @ g[..., None]))[..., 0]
        return cls(P, lam, Q, gam)

    def index(self, rows: Tensor) -> ReducedModel:
        """The models of ``rows`` (a mask or indices), as copies."""
        return ReducedModel(self.P[rows], self.lam[rows], self.Q[rows], self.gam[rows])

    def put(self, rows: Tensor, other: ReducedModel) -> None:
        """Overwrite ``rows`` (a mask or indices) with ``other``'s rows."""
        self.P[rows], self.lam[rows], self.Q[rows], self.gam[rows] = (
            other.P,
            other.lam,
            other.Q,
            other.gam,
        )

    def step(self, radius: Tensor) -> Tensor:
        """The exact trust-region step of every row for its ``radius`` ``(b,)``, ``(b, n)``."""
        lam, Q, gam = self.lam, self.Q, self.gam
        lam_min = lam[:, 0]
        scale = lam.abs().amax(-1).clamp(min=1.0)
        lo = torch.clamp(-lam_min, min=0.0) + 1e-12 * scale

        def norm2(shift: Tensor) -> Tensor:
            return ((gam / (lam + shift[:, None])) ** 2).sum(-1)

        # Newton step where H is positive definite on range(P) and the step fits
        newton_ok = (lam_min > 1e-12 * scale) & (norm2(torch.zeros_like(lam_min)) <= radius**2)
        shift = lo.clone()
        # secular equation 1/|d(s)| = 1/radius by Newton's method from the left (Moré–Sorensen)
        for _ in range(30):
            q2 = norm2(shift)
            dq2 = -2.0 * ((gam**2) / (lam + shift[:, None]) ** 3).sum(-1)
            nrm = q2.sqrt().clamp(min=1e-300)
            phi = 1.0 / nrm - 1.0 / radius
            dphi = -0.5 * dq2 / (q2 * nrm).clamp(min=1e-300)
            new = shift - phi / dphi.clamp(min=1e-300)
            shift = torch.where(phi < 0, torch.maximum(new, lo), shift)  # |d| > radius: raise
            if bool((newton_ok | (phi * radius > -1e-8)).all()):  # |d| within 1e-8 of radius
                break
        shift = torch.where(newton_ok, torch.zeros_like(shift), shift)
        d = -(Q @ (gam / (lam + shift[:, None]))[..., None])[..., 0]
        # hard case (gradient orthogonal to the lowest eigenvector): fill the radius along it
        nrm = d.norm(dim=-1)
        short = (~newton_ok) & (nrm < 0.999 * radius) & (lam_min < 0)
        extra = torch.sqrt(torch.clamp(radius**2 - nrm**2, min=0.0))
        d = d + torch.where(short, extra, torch.zeros_like(extra))[:, None] * Q[:, :, 0]
        return (self.P @ d[..., None])[..., 0]


def kink_step(
    kinks: Kinks,
    d: Tensor,
    g: Tensor,
    H: Tensor,
    A: Tensor,
    free: Tensor,
    radius: Tensor,
    D: Tensor | None,
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """The trust-region step ``(b, n)`` of the model with the penalties of the kinks the
    step crosses (:mod:`pkmpipe.ald.kinks`), from the step ``d`` of the function's own
    model ``(g, H)``; returns it with that model's gradient and Hessian, unscaled and scaled
    (for the pinning rounds)."""
    cross = torch.zeros_like(kinks.mask)
    g2, H2 = g, H
    gS, HS, AS = scaled_model(g, H, A, D)
    for _ in range(KINK_ROUNDS):
        new = kinks.crossing(d)
        if bool((new == cross).all()):
            break
        cross = new
        g2, H2 = kinks.model(g, H, cross)
        gS, HS, AS = scaled_model(g2, H2, A, D)
        d = ReducedModel.of(gS, HS, AS, free).step(radius)
        if D is not None:
            d = d / D
    return d, g2, H2, gS, HS


@dataclass
class NewtonCache:
    """What the Newton inner loop computed at each row's iterate (rows of ``valid`` only):
    a rejected step leaves the iterate, and so all of this, unchanged."""

    valid: np.ndarray  # (B,) bool
    f: Tensor  # (B,)
    g: Tensor  # (B, n)
    H: Tensor  # (B, n, n), the Lagrangian's
    A: Tensor  # (B, 2 d, n)
    free: Tensor  # (B, n)
    chi: Tensor  # (B,)
    reduced: ReducedModel

    @classmethod
    def empty(cls, B: int, n: int, m: int) -> NewtonCache:
        """An empty cache of ``B`` rows, ``n`` variables, ``m`` final-state rows."""

        def zeros(*shape: int) -> Tensor:
            return torch.zeros(shape, dtype=DTYPE)

        return cls(
            np.zeros(B, dtype=bool),
            zeros(B),
            zeros(B, n),
            zeros(B, n, n),
            zeros(B, m, n),
            zeros(B, n),
            zeros(B),
            ReducedModel(zeros(B, n, n), zeros(B, n), zeros(B, n, n), zeros(B, n)),
        )

    def model(self, rows: Tensor) -> ReducedModel:
        """Copies of the cached reduced models of ``rows``."""
        return self.reduced.index(rows)

    def store(
        self,
        rows: Tensor,
        keep: Tensor,
        f: Tensor,
        g: Tensor,
        H: Tensor,
        A: Tensor,
        free: Tensor,
        chi: Tensor,
        model: ReducedModel,
    ) -> None:
        """Keep the values of ``rows[keep]`` (their iterate stays) and drop the others."""
        self.valid[rows.numpy()] = keep.numpy()
        r = rows[keep]
        self.f[r], self.g[r], self.H[r], self.A[r] = f[keep], g[keep], H[keep], A[keep]
        self.free[r], self.chi[r] = free[keep], chi[keep]
        self.reduced.put(r, model.index(keep))


class NewtonMixin(LagrangianMixin, ManifoldMixin):
    """One trust-region Newton iteration of the inner loop."""

    def newton_step(
        self,
        rows: np.ndarray,
        z: Tensor,
        radius: Tensor,
        duals: Duals,
        omega: np.ndarray,
        iters: np.ndarray,
        max_iter: int,
        cache: NewtonCache,
    ) -> tuple[np.ndarray, np.ndarray]:
        """One iteration of the inner loop on ``rows``: minimize each row's AL over the box
        with the final state held, by a projected trust-region Newton step with exact Hessians
        (the TR subproblem solved exactly in the eigenbasis of the reduced Hessian).

        ``z`` ``(B, n)``, ``radius`` ``(B,)`` (trust radii) and ``iters`` (iterations of each
        row's current subproblem) are updated in place for ``rows``, and ``cache`` keeps what
        was computed at the rows whose step was rejected. Where :attr:`step_scale` is set, a
        row's trust region is the ellipsoid ``|D d|_2 <= radius`` of its scale ``D``
        (:func:`scaled_model`). Returns ``(chi, stop)`` per row of ``rows``: the optimality measure at the iterate before the step, and
        whether the row's subproblem is finished (``chi <= omega``, ``max_iter`` reached, a
        collapsed radius or a step below ``STEP_TOL``).
        """
        r_t = torch.as_tensor(rows)
        zr, pr = z[r_t], duals.params(self.data, r_t)
        # rows whose last step was rejected sit where they were: their derivatives are cached
        hit = cache.valid[rows]
        f, g, H, A = cache.f[r_t], cache.g[r_t], cache.H[r_t], cache.A[r_t]
        free, chi_t = cache.free[r_t], cache.chi[r_t]
        if not hit.all():
            m = torch.as_tensor(np.flatnonzero(~hit))
            zm, pm = zr[m], pr.index(m)
            f[m], g[m], Hm = self.exact_derivatives(zm, pm)
            _, A[m] = self.final_jacobian(zm, pm.data)
            with torch.no_grad():
                free[m], rm = self.free_mask(zm, g[m], A[m])
                chi_t[m] = self.optimality(zm, rm)
                # Hessian of the Lagrangian: the AL's plus the final state's curvature
                lam = self.multipliers(zm, g[m], A[m], free[m])
                H[m] = Hm + self.final_curvature(zm, lam)
        chi_r = chi_t.numpy()
        stop = (chi_r <= omega) | (iters[rows] >= max_iter)
        stop |= radius[r_t].numpy() < 1e-13
        go = ~stop
        if not go.any():
            return chi_r, stop
        sel = torch.as_tensor(np.flatnonzero(go))
        zs, gs, Hs, As, fs = zr[sel], g[sel], H[sel], A[sel], f[sel]
        Rs = radius[r_t[sel]]
        fr = free[sel]
        model = cache.model(r_t[sel])
        fresh = torch.as_tensor(~hit[go])
        # the trust region is the ellipsoid |D d| <= radius where the rows have a step scale
        D = None if self.step_scale is None else self.step_scale[r_t[sel]]
        gS, HS, AS = scaled_model(gs, Hs, As, D)
        if bool(fresh.any()):
            model.put(fresh, ReducedModel.of(gS[fresh], HS[fresh], AS[fresh], fr[fresh]))
        d = model.step(Rs)
        if D is not None:
            d = d / D
        g_base, H_base = gs, Hs  # the function's own model, for the prediction and the cache
        kinks = None
        if self.opts.kink_band > 0.0:
            kinks = near_kinks(self, zs, pr.index(sel), self.opts.kink_band)
        if kinks is not None:
            d, gs, Hs, gS, HS = kink_step(kinks, d, g_base, H_base, As, fr, Rs, D)
        # variables the step pushes out of the box are pinned where it leaves the box (on the
        # bound) and the step re-solved on the others: a variable approaching its bound lands on
        # it, instead of being clamped there (which breaks the model) or creeping towards it
        pin = torch.zeros_like(d)
        for _ in range(PIN_ROUNDS):
            out = ((zs + d < self.lo) | (zs + d > self.hi)) & (fr > 0)
            cut = out.any(-1)
            if not bool(cut.any()):
                break
            c = torch.nonzero(cut)[:, 0]
            pin[c] = torch.where(
                out[c], torch.clamp(zs[c] + d[c], self.lo, self.hi) - zs[c], pin[c]
            )
            fr = fr * (~out).to(DTYPE)
            if D is None:
                d[c] = pinned_step(gs[c], Hs[c], As[c], fr[c], Rs[c], pin[c])
            else:
                d[c] = pinned_step(gS[c], HS[c], AS[c], fr[c], Rs[c], pin[c] * D[c]) / D[c]
        zc = torch.clamp(zs + d, self.lo, self.hi)
        ps = pr.index(sel)
        zt = self.restore(zc, ps.data, fr)
        with torch.no_grad():
            ft = self.al_value(zt, ps)
        step = zt - zs
        # model of the step on the manifold: the tangent step with the Lagrangian's Hessian
        dm = zc - zs
        pred = (g_base * dm).sum(-1) + 0.5 * (dm * (H_base @ dm[..., None])[..., 0]).sum(-1)
        if kinks is not None:
            pred = pred + kinks.penalty(dm)
        actual = ft - fs
        ratio = torch.where(pred < 0, actual / pred, torch.zeros_like(pred))
        # below round-off the ratio is noise: take the model's word for a tiny step
        noise = 1e-13 * fs.abs().clamp(min=1.0)
        ok = ((ratio > 1e-4) & (actual <= 0)) | ((-pred < noise) & (actual < noise))
        ok &= torch.isfinite(ft)
        dnorm = (d if D is None else d * D).norm(dim=-1)
        Rs = torch.where(ratio < 0.25, 0.25 * torch.minimum(Rs, dnorm.clamp(min=1e-16)), Rs)
        Rs = torch.where((ratio > 0.75) & (dnorm >= 0.99 * Rs), 2.0 * Rs, Rs)
        radius[r_t[sel]] = Rs.clamp(max=MAX_RADIUS)
        upd = r_t[sel][ok]
        z[upd] = zt[ok]
        iters[rows[go]] += 1
        # a rejected step leaves the row where it was: keep what was computed there
        cache.store(r_t[sel], ~ok, fs, g_base, H_base, As, free[sel], chi_t[sel], model)
        tiny = (step.abs().amax(-1) <= STEP_TOL).numpy() & ok.numpy()
        stop[np.flatnonzero(go)[tiny]] = True
        return chi_r, stop
