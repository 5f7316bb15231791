"""What every part of ALD works on: the batch's structure and variables (:class:`SolverState`)
and the data, multipliers and penalty of the rows an augmented-Lagrangian evaluation covers
(:class:`ALParams`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from pkmpipe.config import SolverConfig
from pkmpipe.ocp.problem import PlanningProblem
from pkmpipe.ocp.transcription import DTYPE, BatchData, Evaluation, Layout, Transcription, evaluate

Tensor = torch.Tensor

#: Inner iterations stop when a trial step no longer changes the iterate by more than this.
STEP_TOL = 1e-14


@dataclass(frozen=True)
class ALParams:
    """Data, multipliers and penalty of the rows an AL evaluation covers."""

    data: BatchData
    rho: Tensor  # (b, m_ineq)
    sigma: Tensor  # (b, m_eq)
    mu: Tensor  # (b,)

    def index(self, rows: Tensor) -> ALParams:
        return ALParams(self.data.index(rows), self.rho[rows], self.sigma[rows], self.mu[rows])


@dataclass(frozen=True)
class Duals:
    """Multipliers of every row: ``rho`` ``(B, m_ineq)``, ``sigma`` ``(B, m_eq)``, and the
    penalties ``mu`` ``(B,)`` (numpy, shared with :class:`_Rows`)."""

    rho: Tensor
    sigma: Tensor
    mu: np.ndarray

    def params(self, data: BatchData, rows: Tensor) -> ALParams:
        mu = torch.as_tensor(self.mu[rows.numpy()], dtype=DTYPE)
        return ALParams(data.index(rows), self.rho[rows], self.sigma[rows], mu)


class SolverState:
    """The structure shared by the parts of a batch solver (set by
    :class:`~pkmpipe.ald.solver.BatchSolver`): the problems and their transcription, the
    variables ``z = (h, v)`` ``(b, n)`` with ``n = (1 + d) N`` (``d`` the task dimension), their
    bounds ``lo``, ``hi`` ``(n,)``, and how the derivatives are taken."""

    problems: list[PlanningProblem]
    tr: Transcription
    opts: SolverConfig
    data: BatchData
    N: int
    d: int
    n: int
    lo: Tensor
    hi: Tensor
    layout: Layout
    linear_final: bool
    structured: bool
    time_col: int
    period_weights: Tensor
    period_derivatives: Callable[..., tuple[Tensor, Tensor, Tensor]]
    period_row_derivatives: Callable[..., tuple[Any, ...]] | None
    warm: list[Any]
    warm_rows: np.ndarray
    #: per-row scale ``D`` ``(B, n)`` of the trust region ``|D d| <= radius``, or ``None``
    #: (the Euclidean ball, every row)
    step_scale: Tensor | None

    def split(self, z: Tensor) -> tuple[Tensor, Tensor]:
        return z[:, : self.N], z[:, self.N :].reshape(-1, self.N, self.d)

    def evaluate(self, z: Tensor, data: BatchData) -> Evaluation:
        h, v = self.split(z)
        return evaluate(self.tr, h, v, data)
