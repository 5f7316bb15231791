"""Second-order jets ``(f, f', f'')`` of elementwise functions of one variable, for the closed-form
derivatives of the machines' laws (:mod:`pkmpipe.ocp.period_derivatives`, the biglide's;
:mod:`pkmpipe.machine.stewart_derivatives`, the Stewart platform's): the arithmetic of
:class:`Jet` and the jet of the smoothed friction law, :func:`friction_jet`.
"""

from __future__ import annotations

import math
from typing import Any

import torch

Tensor = torch.Tensor


class Jet:
    """Second-order jet ``(f, f', f'')`` of an elementwise function of one variable (e.g. the
    biglide's EE abscissa ``x``, a Stewart leg's length ``l``): value, first and second
    derivative, tensors of one shape."""

    __slots__ = ("d0", "d1", "d2")

    def __init__(self, d0: Tensor, d1: Tensor, d2: Tensor) -> None:
        self.d0, self.d1, self.d2 = d0, d1, d2

    def __add__(self, o: Jet | float) -> Jet:
        if isinstance(o, Jet):
            return Jet(self.d0 + o.d0, self.d1 + o.d1, self.d2 + o.d2)
        return Jet(self.d0 + o, self.d1, self.d2)

    def __neg__(self) -> Jet:
        return Jet(-self.d0, -self.d1, -self.d2)

    def __sub__(self, o: Jet) -> Jet:
        return Jet(self.d0 - o.d0, self.d1 - o.d1, self.d2 - o.d2)

    def __mul__(self, o: Jet | Tensor | float) -> Jet:
        if isinstance(o, Jet):
            return Jet(
                self.d0 * o.d0,
                self.d1 * o.d0 + self.d0 * o.d1,
                self.d2 * o.d0 + 2.0 * self.d1 * o.d1 + self.d0 * o.d2,
            )
        return Jet(self.d0 * o, self.d1 * o, self.d2 * o)

    def __truediv__(self, o: Jet) -> Jet:
        r0 = self.d0 / o.d0
        r1 = (self.d1 - r0 * o.d1) / o.d0
        r2 = (self.d2 - 2.0 * r1 * o.d1 - r0 * o.d2) / o.d0
        return Jet(r0, r1, r2)

    def reciprocal(self) -> Jet:
        r0 = 1.0 / self.d0
        r1 = -r0 * r0 * self.d1
        return Jet(r0, r1, -(2.0 * r1 * self.d1 + r0 * self.d2) * r0)

    def sqrt(self) -> Jet:
        r0 = torch.sqrt(self.d0)
        r1 = 0.5 * self.d1 / r0
        return Jet(r0, r1, (0.5 * self.d2 - r1 * r1) / r0)

    def abs(self) -> Jet:
        sign = torch.sign(self.d0)
        return Jet(self.d0 * sign, self.d1 * sign, self.d2 * sign)

    def unsqueeze(self, dim: int) -> Jet:
        return Jet(self.d0.unsqueeze(dim), self.d1.unsqueeze(dim), self.d2.unsqueeze(dim))

    def __getitem__(self, idx: Any) -> Jet:
        return Jet(self.d0[idx], self.d1[idx], self.d2[idx])

    @staticmethod
    def const(value: float, like: Tensor) -> Jet:
        zero = torch.zeros_like(like)
        return Jet(zero + value, zero, zero)

    @staticmethod
    def stack(jets: list[Jet], dim: int) -> Jet:
        return Jet(
            torch.stack([j.d0 for j in jets], dim),
            torch.stack([j.d1 for j in jets], dim),
            torch.stack([j.d2 for j in jets], dim),
        )


def friction_jet(s: Tensor, lin: float, dry: float, eps: float) -> tuple[Tensor, Tensor, Tensor]:
    """The smoothed friction law ``lin s + dry (2/π) atan(s/eps)`` (SPEC §2: joint friction with
    ``F_v, F_c``, task contact with ``C_v, C_d``) and its first two derivatives in the speed
    ``s``, each of ``s``'s shape."""
    z = s / eps
    den = 1.0 + z * z
    c = 2.0 / math.pi
    f0 = lin * s + dry * c * torch.atan(z)
    f1 = dry * c / (eps * den) + lin
    f2 = dry * c * (-2.0 * z) / (eps * eps * den * den)
    return f0, f1, f2
