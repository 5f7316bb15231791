"""The augmented Lagrangian of ALD (SPEC §5, paper eqs. 22–24) of an evaluated transcription.

``L = cost + sigmaᵀ s + (mu/2) |s|² + Σ_i w_i (|max(0, rho_i + mu g_i)|² - rho_i²) / (2 mu)``:
Powell–Hestenes on the equalities ``s = 0``, Rockafellar on the inequalities ``g <= 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from pkmpipe.ocp.transcription import DTYPE, Evaluation, Transcription

Tensor = torch.Tensor


def augmented_lagrangian(
    ev: Evaluation, rho: Tensor, sigma: Tensor, mu: Tensor, weights: Tensor | None = None
) -> Tensor:
    """The augmented Lagrangian per row, ``(b,)``.

    ``rho`` ``(b, m_ineq)`` (``>= 0``) and ``sigma`` ``(b, m_eq)`` the multipliers, ``mu``
    ``(b,)`` the penalties; ``weights`` ``(m_ineq,)`` masks terms of ``g`` (0/1).
    """
    val = ev.cost
    if ev.s.shape[1]:
        val = val + (sigma * ev.s).sum(-1) + 0.5 * mu * (ev.s * ev.s).sum(-1)
    t = torch.clamp(rho + mu[:, None] * ev.g, min=0.0)
    phi = t * t - rho * rho
    if weights is not None:
        phi = phi * weights
    return val + phi.sum(-1) / (2.0 * mu)


def period_weights(tr: Transcription, weights: Tensor) -> Tensor:
    """The row weights ``(m_ineq,)`` of the per-period AL block, as float64, after checking
    that the travel-time row is masked out (:class:`ValueError`: it couples all periods)."""
    time_col = tr.layout().ineq["travel_time"].start
    w = weights.to(DTYPE)
    if float(w[time_col]) != 0.0:
        raise ValueError(
            f"weights[{time_col}] = {float(w[time_col])}: the travel-time row must be masked "
            "out (it couples all periods)"
        )
    return w


@dataclass(frozen=True)
class RowJacobians:
    """The inequality rows beside the block (``Machine.period_row_derivatives()``, e.g.
    :func:`pkmpipe.ocp.stewart_derivatives.period_al_row_derivatives_stewart`): their
    values ``g`` ``(b, m_ineq)`` (those of :func:`pkmpipe.ocp.transcription.evaluate_periods`
    to round-off), the rows asked for ``want`` ``(b, m_ineq)``, their Jacobians in their
    period's ``u_k`` ``Ju`` ``(b, m_ineq, m)`` (the travel-time row's is zero: it couples all
    periods) and ``period`` ``(m_ineq,)``, the period each row's ``u_k`` is that of."""

    g: Tensor
    want: Tensor
    Ju: Tensor
    period: Tensor
