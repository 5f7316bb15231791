"""The shrinking-horizon controller (SPEC §11): re-plan to the goal at every sample.

At sample ``k`` the controller measures the plant's state ``(X_k, Ẋ_k)`` and re-plans the
remaining ``N - k`` periods to the goal: the periods ``h_k … h_{N-1}`` of the plan are kept
(so they stay in ``[h_min, h_max]``) and the accelerations ``v_k … v_{N-1}`` of the current plan
(the nominal plan at ``k = 0``, the last re-plan afterwards) are moved onto ``X_N = X_T``,
``Ẋ_N = 0`` from the measured state by the online planner's exact projection (the
minimum-norm correction of ``v``, SPEC §10). It then applies the model's decoupling law with PD
feedback on the re-planned reference from the measured state over the first period
(:class:`pkmpipe.execution.laws.ComputedTorque`).

The force reserve (``execute.force_reserve``, 10% by default). A nominal plan that is optimal
for the model rides its force limits where time is tight; a heavier or stiffer plant then
needs more than the drives have, the feedback saturates, and where that happens in the last
periods (braking into the goal) the machine arrives still moving. So each re-plan is checked on
the model: where its forces at a period end pass ``(1 - reserve)`` of a limit, those periods
are stretched at fixed velocity steps (the online planner's
:func:`~pkmpipe.online.repair.stretch_periods`, never beyond ``h_max``) and the plan is
projected again. Measured on 120 moves (testing + fresh, default model): on a 250 kg plant the
share of saturated periods falls from 1.8% to 0.2% and the worst final speed from 8e-4 to
1.4e-4 m/s, for 0.07% more travel time and the same median cost ratio (1.0007 against
1.0006).

The tail. The final state is ``2 n`` linear equations in ``v``; one period has ``n`` unknowns,
so a re-plan needs at least two free periods (with two it is square: the unique ``v`` that
reaches the goal at rest, well conditioned for periods in ``[h_min, h_max]``: its determinant
per axis is ``½ h_a h_b (h_a + h_b)``). The controller re-plans while ``N - k >= min_free``
(``execute.min_free``, at least 2); in the last ``min_free - 1`` periods it no longer
re-anchors: it tracks the last plan, whose reference ends exactly at the goal at rest, and
the PD feedback pulls the plant onto it. The final error is then the tracking error over the
last ``min_free`` periods, not an unsolvable projection.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pkmpipe.config import Config
from pkmpipe.execution.laws import ComputedTorque, reference
from pkmpipe.ocp.projection import project_to_goal
from pkmpipe.ocp.transcription import BatchData, Transcription, period_end_forces, rollout
from pkmpipe.online.repair import stretch_periods

#: ``project(h, v, X0, Xd0, goal)``: ``v`` ``(b, M, n)`` (m/s²) corrected for the periods ``h``
#: ``(b, M)`` (s) so that the exact rollout from ``(X0, Xd0)`` ``(b, n)`` (m, m/s) ends at
#: ``goal`` ``(b, n)`` (m) at rest; the online planner's
#: :func:`~pkmpipe.ocp.projection.project_to_goal` by default.
Projector = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class ShrinkingHorizon:
    """The re-planning controller on a batch of moves (the :class:`~.loop.Controller` protocol).

    Parameters
    ----------
    config : Config
        The planner's model: the decoupling law's parameters (``machine``), the force limits
        and ``h_max`` (``limits``).
    h, v : ndarray (B, N), (B, N, n)
        The nominal plan (s, m/s²); ``v`` is re-planned in place of a copy.
    goals : ndarray (B, n)
        Goal positions (m).
    kp, kd : float
        PD gains (1/s², 1/s).
    min_free : int
        Fewest periods a re-plan projects (at least 2).
    reserve : float
        Force reserve kept for the feedback, in ``[0, 1)``: a re-plan whose forces on the model
        pass ``(1 - reserve)`` of a limit at a period end gets those periods stretched (the
        online planner's :func:`~pkmpipe.online.repair.stretch_periods`, within ``h_max``) and
        is projected again (0: the periods are never changed).
    project : Projector
    """

    config: Config
    h: np.ndarray
    v: np.ndarray
    goals: np.ndarray
    kp: float
    kd: float
    min_free: int = 2
    reserve: float = 0.0
    project: Projector = project_to_goal
    name: str = "replan"
    anchor_X: np.ndarray = field(init=False)
    anchor_Xd: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.min_free < 2:
            raise ValueError(f"min_free = {self.min_free} must be at least 2")
        if not 0.0 <= self.reserve < 1.0:
            raise ValueError(f"reserve = {self.reserve} must lie in [0, 1)")
        self.v = np.array(self.v, dtype=float)
        self.h = np.array(self.h, dtype=float)
        self.anchor_X = np.full(self.goals.shape, np.nan)
        self.anchor_Xd = np.full(self.goals.shape, np.nan)

    def period(
        self, k: int, rows: np.ndarray, X: np.ndarray, Xd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, ComputedTorque]:
        N = self.h.shape[1]
        if N - k >= self.min_free:
            self.v[rows, k:] = np.asarray(
                self.project(self.h[rows, k:], self.v[rows, k:], X, Xd, self.goals[rows])
            )
            if self.reserve > 0.0:
                self._keep_reserve(k, rows, X, Xd)
            self.anchor_X[rows], self.anchor_Xd[rows] = X, Xd
        else:  # the tail: the last plan's state at k, from its reference of the period before
            self.anchor_X[rows], self.anchor_Xd[rows] = reference(
                self.anchor_X[rows], self.anchor_Xd[rows], self.v[rows, k - 1], self.h[rows, k - 1]
            )
        hk, vk = self.h[rows, k], self.v[rows, k]
        law = ComputedTorque(
            self.config.machine, self.anchor_X[rows], self.anchor_Xd[rows], vk, self.kp, self.kd
        )
        return hk, vk, law

    def _keep_reserve(self, k: int, rows: np.ndarray, X: np.ndarray, Xd: np.ndarray) -> None:
        """Stretch the re-planned periods ``k …`` of ``rows`` whose model forces pass
        ``(1 - reserve)`` of a limit, keeping the velocity steps ``h_j v_j``, and project again
        from the measured state; a few rounds (stretching moves the path, the projection
        moves it back)."""
        lim = self.config.limits
        tr = Transcription(self.config, (), False)
        tmin, tmax = np.asarray(lim.tau_min), np.asarray(lim.tau_max)
        hi, lo = (1.0 - self.reserve) * tmax, (1.0 - self.reserve) * tmin
        for _ in range(RESERVE_ROUNDS):
            h, v, goals = self.h[rows, k:], self.v[rows, k:], self.goals[rows]
            Xs, Xds = rollout(tr, h, v, BatchData.from_arrays(X, goals, Xd))
            M = h.shape[1]
            both = period_end_forces(tr, Xs[:, :-1], Xds[:, :-1], Xs[:, 1:], Xds[:, 1:], v)
            over = ((both > hi) | (both < lo)).any(axis=(1, 2))
            if not over.any():
                return
            # only the moves over the reserve from here on
            rows, X, Xd, h, v, goals = rows[over], X[over], Xd[over], h[over], v[over], goals[over]
            Xs, Xds, both = Xs[over], Xds[over], both[over]
            rest = period_end_forces(
                tr, Xs[:, :-1], Xds[:, :-1], Xs[:, 1:], Xds[:, 1:], np.zeros_like(v)
            )
            h2 = stretch_periods(
                h,
                (both[:, :M], both[:, M:]),
                (rest[:, :M], rest[:, M:]),
                tmin,
                tmax,
                self.reserve,
                lim.h_max,
            )
            self.h[rows, k:] = h2
            self.v[rows, k:] = np.asarray(self.project(h2, v * (h / h2)[..., None], X, Xd, goals))


#: Rounds of :meth:`ShrinkingHorizon._keep_reserve`.
RESERVE_ROUNDS = 3
