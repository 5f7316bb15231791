"""Verification of a plan (SPEC §4, §10 step 3): its cost terms, the worst scaled violation of
every constraint kind and the constraints active, batched.

One home for the figures an ALD result reports and an online plan is judged by: ALD's
:class:`~pkmpipe.result.PlanResult` takes its ``violations`` and ``active`` from
:func:`score`, and the online planner verifies its proposals with the same call, so a learned
plan and an ALD plan are scored identically. Runs on numpy arrays (fast, for the online
planner) or torch tensors (the solver), the namespace of ``h``; the figures come back as numpy.

Kinds (SPEC §4): the penalized inequalities of the transcription's layout (``force``,
``velocity``, ``workspace``, ``conditioning``, ``travel_time``, ``passage``), then
``final_state`` (the worst final-state residual, m and m/s, which the projection makes ~1e-16),
``period`` (s outside the bounds) and ``acceleration`` (scaled by ``a_max``). Every figure is
0 where the constraint holds; a scaled violation of 1e-3 is 0.1% of the limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pkmpipe.ocp.transcription import BatchData, Evaluation, Transcription, evaluate

#: A constraint counts as active when its scaled value is within this of zero.
ACTIVE_TOL = 1e-5
#: Slack (s, m/s²) within which a period or an acceleration counts as on its bound.
BOUND_TOL = 1e-9
#: A plan is feasible when its worst scaled violation (final state aside) is at most this.
FEASIBLE_TOL = 1e-6
#: ... and it reaches the goal at rest when its final-state residual is at most this (m, m/s).
GOAL_TOL = 1e-9


@dataclass(frozen=True)
class Scores:
    """Verification figures of ``B`` plans (numpy arrays of shape ``(B,)``).

    Attributes
    ----------
    cost, cost_energy, cost_kinetic, cost_time :
        Eq. 17 and its terms.
    violations : dict of str to ndarray
        Worst violation per kind (module docstring).
    active : dict of str to ndarray of int
        Active constraints per kind.
    final_position_error : ndarray
        ``|X_N - X_T|`` (m).
    final_speed : ndarray
        ``|Ẋ_N|`` (m/s).
    worst_scaled_violation : ndarray
        The worst of :attr:`violations` per plan, final state aside (it has its own tolerance).
    """

    cost: np.ndarray
    cost_energy: np.ndarray
    cost_kinetic: np.ndarray
    cost_time: np.ndarray
    violations: dict[str, np.ndarray]
    active: dict[str, np.ndarray]
    final_position_error: np.ndarray
    final_speed: np.ndarray
    worst_scaled_violation: np.ndarray

    @property
    def n(self) -> int:
        return int(self.cost.shape[0])

    @property
    def max_violation(self) -> np.ndarray:
        """The worst of :attr:`violations` per plan, final state included (as ALD reports)."""
        return np.maximum(self.worst_scaled_violation, self.violations["final_state"])

    @property
    def feasible(self) -> np.ndarray:
        """Every constraint within :data:`FEASIBLE_TOL` and the goal at rest within
        :data:`GOAL_TOL`, ``(B,)`` bool."""
        return (self.worst_scaled_violation <= FEASIBLE_TOL) & (
            self.violations["final_state"] <= GOAL_TOL
        )

    def violations_of(self, i: int) -> dict[str, float]:
        return {k: float(v[i]) for k, v in self.violations.items()}

    def active_of(self, i: int) -> dict[str, int]:
        return {k: int(v[i]) for k, v in self.active.items()}


def score(
    tr: Transcription,
    h: Any,
    v: Any,
    data: BatchData,
    ev: Evaluation | None = None,
    rho: Any = None,
) -> Scores:
    """Score ``B`` plans: ``h`` ``(B, N)`` (s), ``v`` ``(B, N, n)`` (m/s²).

    ``ev`` is their :func:`~pkmpipe.ocp.transcription.evaluate` if already computed; ``rho``
    ``(B, m_ineq)`` the solver's multipliers (a constraint with a positive multiplier counts as
    active too), ``None`` for a plan that has none.
    """
    if ev is None:
        ev = evaluate(tr, h, v, data)
    g = _numpy(ev.g)
    B = g.shape[0]
    layout = tr.layout()
    kinds, starts = layout.segments
    (hlo, hhi), _ = tr.bounds()
    hn = _numpy(h)
    N = hn.shape[1]
    av = np.abs(_numpy(v)).reshape(B, N, -1)  # (B, N, n)
    vhi = tr.constants["a_max"]  # per task axis, broadcast over the periods
    # every kind's worst violation in one pass over g and the period and acceleration rows
    # (contiguous, in this order); (|v| - a_max) / a_max is the acceleration's scaled violation
    rows = np.concatenate([g, hlo - hn, hn - hhi, ((av - vhi) / vhi).reshape(B, -1)], axis=1)
    worst = np.maximum.reduceat(np.maximum(rows, 0.0), [*starts, g.shape[1], g.shape[1] + 2 * N], 1)
    violations: dict[str, np.ndarray] = {}
    active: dict[str, np.ndarray] = {}
    count = None
    if kinds:
        on = g > -ACTIVE_TOL
        if rho is not None:
            on |= _numpy(rho) > 0
        count = np.add.reduceat(on, starts, axis=1)
    j = 0
    for kind, sl in layout.ineq.items():  # in layout order; kinds without rows hold zeros
        if sl.stop > sl.start:
            violations[kind], active[kind] = worst[:, j], count[:, j]  # type: ignore[index]
            j += 1
        else:
            violations[kind], active[kind] = np.zeros(B), np.zeros(B, dtype=int)
    worst_scaled = worst.max(axis=1)
    if layout.n_eq:
        violations["passage"] = np.abs(_numpy(ev.s)).max(axis=1)
        active["passage"] = np.full(B, layout.n_eq)
        worst_scaled = np.maximum(worst_scaled, violations["passage"])
    final = _numpy(ev.final)
    n = final.shape[1] // 2
    violations["final_state"] = np.abs(final).max(axis=1)
    if hhi > hlo:
        active["period"] = ((hn <= hlo + BOUND_TOL) | (hn >= hhi - BOUND_TOL)).sum(axis=1)
    active["acceleration"] = (av >= vhi - BOUND_TOL).sum(axis=(1, 2))
    violations["period"], violations["acceleration"] = worst[:, -2], worst[:, -1]
    norms = np.sqrt((final.reshape(B, 2, n) ** 2).sum(axis=2))  # |X_N - X_T|, |Ẋ_N|
    return Scores(
        cost=_numpy(ev.cost),
        cost_energy=_numpy(ev.cost_energy),
        cost_kinetic=_numpy(ev.cost_kinetic),
        cost_time=_numpy(ev.cost_time),
        violations=violations,
        active=active,
        final_position_error=norms[:, 0],
        final_speed=norms[:, 1],
        worst_scaled_violation=worst_scaled,
    )


def _numpy(a: Any) -> np.ndarray:
    if isinstance(a, np.ndarray):
        return a
    return np.asarray(a.detach().numpy())
