"""The sampled control loop: a controller drives a batch of moves on a plant for ``N`` periods.

At every sample ``k`` the loop measures the plant's state (true state plus the sensors' error),
asks the controller for the period ``h_k``, the planned acceleration ``v_k`` and the force law
of the period, and integrates the plant over the period (:func:`pkmpipe.execution.plant.advance`).
A move whose state leaves the machine's reachable region, or whose controller returns
non-finite values, is marked ``diverged`` and stops; its later samples are NaN.

:class:`Execution` records everything; :func:`score` gives the per-move figures of SPEC §11:
final position and speed error, worst force saturation, cost (eq. 17's integrand integrated
along the executed motion, with the forces the plant received) and travel time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pkmpipe.config import Config
from pkmpipe.evaluation.rollout import _reachable
from pkmpipe.execution.plant import PeriodLaw, PeriodNoise, Plant, advance


class Controller(Protocol):
    """What the loop asks of a controller at every sample."""

    #: ``replan``, ``open_loop``, ``stepwise``, …
    name: str

    def period(
        self, k: int, rows: np.ndarray, X: np.ndarray, Xd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, PeriodLaw]:
        """For the moves ``rows`` ``(b,)`` at sample ``k``, from the measured state ``X, Xd``
        ``(b, n)``: the period ``h_k`` ``(b,)`` (s), the planned ``v_k`` ``(b, n)`` (m/s²) and
        the force law over the period (its forces ``(b, n_act)``, N)."""
        ...


@dataclass(frozen=True)
class Execution:
    """One controller's run on a batch of ``B`` moves (NaN after a move diverged).

    Attributes
    ----------
    controller : str
    starts, goals : ndarray (B, n)
        Rest positions at both ends (m).
    h : ndarray (B, N)
        Periods (s).
    v : ndarray (B, N, n)
        Planned accelerations ``v_k`` the controller commanded (m/s²).
    X, Xd : ndarray (B, N+1, n)
        The plant's true state at every sample (m, m/s).
    X_meas, Xd_meas : ndarray (B, N, n)
        The state measured at the start of every period (m, m/s).
    tau_start, tau_end : ndarray (B, N, n_act)
        Forces the plant received at both ends of every period (N).
    saturation : ndarray (B, N)
        Worst commanded force over each period as a fraction of its limit (> 1: saturated).
    effort, speed2 : ndarray (B, N)
        Time integrals over each period of ``Σ_i (tau_i / tau_max,i)²`` (s) and ``|Ẋ|²``
        (m²/s) along the motion.
    diverged : ndarray (B,) of bool
    plan_seconds : ndarray (N,)
        Wall time of the controller's computation at each sample, for the whole batch (s).
    """

    controller: str
    starts: np.ndarray
    goals: np.ndarray
    h: np.ndarray
    v: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    X_meas: np.ndarray
    Xd_meas: np.ndarray
    tau_start: np.ndarray
    tau_end: np.ndarray
    saturation: np.ndarray
    effort: np.ndarray
    speed2: np.ndarray
    diverged: np.ndarray
    plan_seconds: np.ndarray


def run_controller(
    controller: Controller,
    plant: Plant,
    starts: np.ndarray,
    goals: np.ndarray,
    N: int,
    draws: np.ndarray,
    n_act: int,
) -> Execution:
    """Run ``controller`` on ``plant`` for ``N`` periods from rest at ``starts`` ``(B, n)``.

    ``draws`` ``(B, N, n_act + 2 n)``: the standard normal noise of every move and period
    (:func:`pkmpipe.execution.plant.noise_draws`).
    """
    B, n = starts.shape
    nan = np.nan
    X, Xd = np.full((B, N + 1, n), nan), np.full((B, N + 1, n), nan)
    Xm, Xdm = np.full((B, N, n), nan), np.full((B, N, n), nan)
    h, v = np.full((B, N), nan), np.full((B, N, n), nan)
    tau0, tau1 = np.full((B, N, n_act), nan), np.full((B, N, n_act), nan)
    sat, effort, speed2 = np.full((B, N), nan), np.full((B, N), nan), np.full((B, N), nan)
    plan_seconds = np.zeros(N)
    X[:, 0], Xd[:, 0] = starts, 0.0
    alive = _reachable(starts, plant.machine)
    for k in range(N):
        rows = np.flatnonzero(alive)
        if rows.size == 0:
            break
        noise = PeriodNoise.of(plant, draws[rows, k], n_act)
        Xk, Xdk = X[rows, k], Xd[rows, k]
        mX, mXd = Xk + noise.error_X, Xdk + noise.error_Xd
        t0 = time.perf_counter()
        hk, vk, law = controller.period(k, rows, mX, mXd)
        plan_seconds[k] = time.perf_counter() - t0
        ok = np.isfinite(hk) & np.isfinite(vk).all(axis=1)
        hk = np.where(ok, hk, plant.dt_max)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            out = advance(plant, Xk, Xdk, hk, law, noise)
            good = (
                ok
                & _reachable(out.X, plant.machine)
                & np.isfinite(out.Xd).all(axis=1)
                & np.isfinite(out.tau_start).all(axis=1)
                & np.isfinite(out.tau_end).all(axis=1)
            )
        keep = rows[good]
        X[keep, k + 1], Xd[keep, k + 1] = out.X[good], out.Xd[good]
        Xm[keep, k], Xdm[keep, k] = mX[good], mXd[good]
        h[keep, k], v[keep, k] = hk[good], vk[good]
        tau0[keep, k], tau1[keep, k] = out.tau_start[good], out.tau_end[good]
        sat[keep, k] = out.saturation[good]
        effort[keep, k], speed2[keep, k] = out.effort[good], out.speed2[good]
        alive[rows[~good]] = False
    return Execution(
        controller.name,
        starts,
        goals,
        h,
        v,
        X,
        Xd,
        Xm,
        Xdm,
        tau0,
        tau1,
        sat,
        effort,
        speed2,
        ~alive,
        plan_seconds,
    )


@dataclass(frozen=True)
class ExecutionScore:
    """Per-move figures of an :class:`Execution` (NaN for a diverged move), each ``(B,)``.

    ``final_position_error`` ``|X_N - X_T|`` (m) and ``final_speed`` ``|Ẋ_N|`` (m/s) of the true
    final state; ``worst_saturation`` the largest commanded force as a fraction of its limit;
    ``saturated_periods`` the number of periods in which it exceeded 1; ``cost`` the cost of
    eq. 17 as the time integral of its integrand along the executed motion (the forces the
    plant received), with its terms; ``travel_time`` ``Σ h_k`` (s).

    Why the integral and not eq. 17's quadrature at the period ends: under feedback the applied
    force is not the smooth profile the quadrature assumes (at every sample the reference is
    re-anchored and the PD term restarts from zero), so the end-point rule would misread the
    effort actually spent, by about 1% on a mismatched plant. The true-plant optimum it is
    compared with is integrated the same way (:func:`pkmpipe.execution.baselines.executed_cost`).
    """

    final_position_error: np.ndarray
    final_speed: np.ndarray
    worst_saturation: np.ndarray
    saturated_periods: np.ndarray
    cost: np.ndarray
    cost_energy: np.ndarray
    cost_kinetic: np.ndarray
    cost_time: np.ndarray
    travel_time: np.ndarray
    diverged: np.ndarray


def score(execution: Execution, config: Config) -> ExecutionScore:
    """The figures of ``execution``; the cost with ``config``'s weights and ``v_max``."""
    e, c = execution, config.cost
    energy = c.w_e * e.effort.sum(axis=1)
    kinetic = c.w_v * e.speed2.sum(axis=1) / config.limits.v_max**2
    ttime = c.w_t * e.h.sum(axis=1)
    sat = np.where(e.diverged[:, None], np.nan, e.saturation)
    return ExecutionScore(
        final_position_error=np.linalg.norm(e.X[:, -1] - e.goals, axis=-1),
        final_speed=np.linalg.norm(e.Xd[:, -1], axis=-1),
        worst_saturation=sat.max(axis=1),
        saturated_periods=(sat > 1.0).sum(axis=1),
        cost=energy + kinetic + ttime,
        cost_energy=energy,
        cost_kinetic=kinetic,
        cost_time=ttime,
        travel_time=e.h.sum(axis=1),
        diverged=e.diverged,
    )
