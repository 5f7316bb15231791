"""The kinks of the augmented Lagrangian in the Newton model (``solver.kink_band``).

The penalty of an inequality, ``Phi = max(0, t)² / (2 mu)`` with ``t = rho + mu g``, is only
once differentiable: its curvature ``mu ∇g ∇gᵀ`` switches on where ``t`` crosses zero. The exact
Hessian at an iterate sees the constraints active there (``t > 0``) and not an inactive one the
step activates, so near such a kink the quadratic model under-estimates the function, the step
is rejected and the radius collapses; at a degenerate optimum (a constraint at its limit with a
zero multiplier) the iterates ride the kink and repeat that for hundreds of iterations.

Here the model gains, for the inactive constraints near their kink (``-mu band < t <= 0``),
their linearized penalty ``max(0, t + mu ∇g·d)² / (2 mu)``: piecewise quadratic, exact for a
linear ``g``. The step is found by active-set rounds on the crossing set (a constraint the step
activates enters with its quadratic ``(t + mu ∇g·d)² / (2 mu)``; one it no longer activates
leaves), and the predicted reduction counts the piecewise term as it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pkmpipe.ald.state import ALParams, SolverState
from pkmpipe.ocp.transcription import DTYPE

Tensor = torch.Tensor

#: Active-set rounds of the crossing set per step.
KINK_ROUNDS = 4


@dataclass(frozen=True)
class Kinks:
    """Inactive constraints near their kink at ``b`` iterates: ``mask`` ``(b, m)`` (which),
    ``t = rho + mu g`` ``(b, m)``, ``a = ∇_z g`` ``(b, m, n)`` (zero off the mask) and the
    penalties ``mu`` ``(b,)``."""

    mask: Tensor
    t: Tensor
    a: Tensor
    mu: Tensor

    def crossing(self, d: Tensor) -> Tensor:
        """The constraints the linearized step ``d`` ``(b, n)`` activates, ``(b, m)``."""
        return self.mask & (self.t + self.mu[:, None] * torch.einsum("bin,bn->bi", self.a, d) > 0)

    def model(self, g: Tensor, H: Tensor, cross: Tensor) -> tuple[Tensor, Tensor]:
        """Gradient ``(b, n)`` and Hessian ``(b, n, n)`` of the model with the ``cross``
        constraints' penalties ``(t + mu a·d)² / (2 mu)`` added (up to a constant)."""
        w = cross.to(DTYPE)
        g2 = g + torch.einsum("bi,bin->bn", w * self.t, self.a)
        H2 = H + torch.einsum("bi,bin,bim->bnm", w * self.mu[:, None], self.a, self.a)
        return g2, H2

    def penalty(self, d: Tensor) -> Tensor:
        """The piecewise term of the model at the step ``d`` ``(b, n)``, ``(b,)``."""
        t = torch.clamp(self.t + self.mu[:, None] * torch.einsum("bin,bn->bi", self.a, d), min=0)
        return (self.mask.to(DTYPE) * t * t).sum(-1) / (2.0 * self.mu)


def near_kinks(state: SolverState, z: Tensor, prm: ALParams, band: float) -> Kinks | None:
    """The inactive constraints within ``mu band`` of their kink at ``z`` ``(b, n)`` (``g``
    scaled: within ``band`` of the shifted limit ``g = -rho / mu``), their gradients by reverse
    mode through the evaluation; ``None`` where there is none."""
    with torch.enable_grad():
        zz = z.detach().clone().requires_grad_(True)
        gz = state.evaluate(zz, prm.data).g
        t = prm.rho + prm.mu[:, None] * gz.detach()
        mask = (t <= 0) & (t > -prm.mu[:, None] * band)
        if not bool(mask.any()):
            return None
        r, i = torch.nonzero(mask, as_tuple=True)
        seeds = torch.zeros((r.numel(), *t.shape), dtype=DTYPE)
        seeds[torch.arange(r.numel()), r, i] = 1.0
        (grads,) = torch.autograd.grad(gz, zz, seeds, is_grads_batched=True)
    a = torch.zeros((*t.shape, z.shape[1]), dtype=DTYPE)
    a[r, i] = grads[torch.arange(r.numel()), r]
    return Kinks(mask, t, a, prm.mu)
