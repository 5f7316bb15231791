"""Random iterates of ALD's per-period AL block, one home for what the closed-form period
derivatives are tested at (``test_period_derivatives``, the biglide; ``test_stewart_derivatives``,
the Stewart platform): ``import period_points`` (``tests/`` is on the import path, as for
``cli_checks``)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pkmpipe.ocp.initial import initial_guess
from pkmpipe.ocp.integrators import step_exact
from pkmpipe.ocp.problem import PlanningProblem
from pkmpipe.ocp.transcription import (
    DTYPE,
    BatchData,
    Evaluation,
    Transcription,
    evaluate_periods,
    rollout,
)

Tensor = torch.Tensor


@dataclass(frozen=True)
class Iterate:
    """A batch's local variables ``U`` ``(b, N, 3 d + 1)`` (``u_k = (X_k, Ẋ_k, v_k, h_k)`` of
    every period), multipliers, penalties and row weights (the travel-time row masked out)."""

    tr: Transcription
    data: BatchData
    U: Tensor
    rho: Tensor
    sigma: Tensor
    mu: Tensor
    weights: Tensor

    @property
    def locals(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``Xk, Xdk, vk`` ``(b, N, d)`` and ``hk`` ``(b, N)``, views of ``U``."""
        return split(self.U)

    @property
    def multipliers(self) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        return self.rho, self.sigma, self.mu, self.weights

    @property
    def args(self) -> tuple[Any, ...]:
        """The arguments of a per-period derivative function, in its order."""
        return (self.tr, *self.locals, self.data, *self.multipliers)

    def evaluation(self) -> Evaluation:
        return evaluation(self.tr, *self.locals, self.data)


def split(U: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """``Xk, Xdk, vk`` ``(b, N, d)`` and ``hk`` ``(b, N)``: views of ``U`` ``(b, N, 3 d + 1)``."""
    d = (U.shape[-1] - 1) // 3
    return U[..., :d], U[..., d : 2 * d], U[..., 2 * d : 3 * d], U[..., 3 * d]


def evaluation(
    tr: Transcription, Xk: Tensor, Xdk: Tensor, vk: Tensor, hk: Tensor, data: BatchData
) -> Evaluation:
    """``evaluate_periods`` with every period's end state by ``step_exact``."""
    X1, Xd1 = step_exact(Xk, Xdk, vk, hk)
    return evaluate_periods(tr, Xk, Xdk, X1, Xd1, hk, vk, data)


def random_iterate(
    problems: Sequence[PlanningProblem],
    seed: int,
    scale: tuple[float, float, float] | None,
) -> Iterate:
    """The problems' initial guesses, perturbed (``scale``: standard deviations of the noise on
    ``X``, ``Ẋ``, ``v``; ``h`` times ``1 + 0.2 N(0, 1)``, at least ``0.2 h``), with random
    multipliers that make about half the inequality rows active (``rho + mu g = mu |g| N(0, 1)``,
    a fifth of them zeroed) and random ``sigma``; ``scale = None``: the initial guesses
    themselves, zero multipliers. Penalties ``mu`` uniform in ``[5, 500]``."""
    rng = np.random.default_rng(seed)
    tr, data = Transcription.of(problems[0]), BatchData.of(problems)
    h0, v0 = zip(*(initial_guess(p) for p in problems), strict=True)
    h = torch.tensor(np.array(h0), dtype=DTYPE)
    v = torch.tensor(np.array(v0), dtype=DTYPE)
    X, Xd = rollout(tr, h, v, data)
    Xk, Xdk = X[:, :-1], Xd[:, :-1]

    def noise(*shape: int) -> Tensor:
        return torch.tensor(rng.standard_normal(shape), dtype=DTYPE)

    if scale is not None:
        Xk = Xk + scale[0] * noise(*Xk.shape)
        Xdk = Xdk + scale[1] * noise(*Xdk.shape)
        v = v + scale[2] * noise(*v.shape)
        h = h * (1.0 + 0.2 * noise(*h.shape)).clamp(min=0.2)
    U = torch.cat([Xk, Xdk, v, h[..., None]], -1)
    b = h.shape[0]
    layout = tr.layout()
    mu = torch.tensor(rng.uniform(5.0, 500.0, b), dtype=DTYPE)
    if scale is None:
        rho = torch.zeros(b, layout.n_ineq, dtype=DTYPE)
        sigma = torch.zeros(b, layout.n_eq, dtype=DTYPE)
    else:
        g = evaluation(tr, *split(U), data).g
        rho = torch.clamp(-mu[:, None] * g + mu[:, None] * g.abs() * noise(*g.shape), min=0.0)
        rho = rho * torch.tensor(rng.uniform(size=g.shape) > 0.2, dtype=DTYPE)
        sigma = noise(b, layout.n_eq)
    weights = torch.ones(layout.n_ineq, dtype=DTYPE)
    weights[layout.ineq["travel_time"]] = 0.0
    return Iterate(tr, data, U, rho, sigma, mu, weights)
