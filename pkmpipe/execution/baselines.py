"""What the re-planning controller is compared with, on the same plant and moves (SPEC §11).

- :class:`OpenLoop`: the nominal plan executed open loop: the forces of the model's decoupling
  law along the planned trajectory, replayed against time whatever the plant does (on a plant
  equal to the model it reproduces the plan exactly).
- :class:`StepWise`: the paper's step-wise NeFuMOP (SPEC §7, as
  :func:`pkmpipe.evaluation.rollout.closed_loop` runs it) on the plant: at every sample the
  learned map gives ``tau_k, h_k`` from the measured state (and goal), ``h_k`` is clipped into
  ``[h_min, h_max]``, ``tau_k`` becomes the acceleration ``v_k`` it produces on the model, and
  ``v_k`` is applied over the period with the same computed-torque law as the re-planning
  controller (PD feedback on the one-period reference from the measured state).
- :func:`true_plant_optima`: the ALD optimum of each move computed with the plant's true
  parameters, the reference of the cost ratio; :func:`executed_cost` its cost as the
  controllers' costs are measured (the cost integrand along its exact execution on the plant).
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass

import numpy as np

from pkmpipe.config import Config
from pkmpipe.evaluation.rollout import INPUT_KINDS, PlannerFn, acceleration_for_force
from pkmpipe.exceptions import ConfigError
from pkmpipe.execution.laws import ComputedTorque, Feedforward
from pkmpipe.execution.plant import Plant
from pkmpipe.machine.base import Machine
from pkmpipe.ocp.transcription import BatchData, Transcription, rollout
from pkmpipe.result import PlanResult


@dataclass
class OpenLoop:
    """The nominal plan ``(h, v)`` ``(B, N)``, ``(B, N, n)`` replayed open loop from ``starts``,
    with the decoupling law of ``config.machine`` (the model)."""

    config: Config
    h: np.ndarray
    v: np.ndarray
    starts: np.ndarray
    name: str = "open_loop"

    def __post_init__(self) -> None:
        tr = Transcription(self.config, (), False)
        data = BatchData.from_arrays(self.starts, self.starts)
        self.X, self.Xd = rollout(tr, self.h, self.v, data)  # the plan's states

    def period(
        self, k: int, rows: np.ndarray, X: np.ndarray, Xd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, Feedforward]:
        vk = self.v[rows, k]
        law = Feedforward(self.config.machine, self.X[rows, k], self.Xd[rows, k], vk)
        return self.h[rows, k], vk, law


@dataclass
class StepWise:
    """The paper's step-wise planner ``planner_fn`` (``(b, d) -> (b, n_act + 1)``: forces, N,
    and the period, s) in closed loop on the plant; the model (``config.machine``) turns the
    forces into ``v_k`` and applies them, the periods are clipped to ``config.limits``.

    ``inputs``: ``state`` (``X, Ẋ``) or ``state+goal`` (adds the goal, from ``goals``).
    """

    config: Config
    planner_fn: PlannerFn
    goals: np.ndarray
    inputs: str
    kp: float
    kd: float
    name: str = "stepwise"

    def __post_init__(self) -> None:
        if self.inputs not in INPUT_KINDS:
            raise ConfigError(
                f"inputs = {self.inputs!r} is not allowed; allowed: {', '.join(INPUT_KINDS)}"
            )

    def period(
        self, k: int, rows: np.ndarray, X: np.ndarray, Xd: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, ComputedTorque]:
        feats = [X, Xd] if self.inputs == "state" else [X, Xd, self.goals[rows]]
        out = np.asarray(self.planner_fn(np.concatenate(feats, axis=1)), dtype=float)
        if out.ndim != 2 or out.shape[0] != rows.size:
            raise ConfigError(
                f"the planner returned shape {out.shape} for {rows.size} inputs; expected "
                "(n, n_act + 1): forces (N), h (s)"
            )
        lim, model = self.config.limits, self.config.machine
        hk = np.clip(out[:, -1], lim.h_min, lim.h_max)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            vk = np.asarray(acceleration_for_force(X, Xd, out[:, :-1], model))
        return hk, vk, ComputedTorque(model, X, Xd, vk, self.kp, self.kd)


def true_plant_optima(
    starts: np.ndarray, goals: np.ndarray, config: Config, plant: Machine
) -> list[PlanResult]:
    """The ALD optimum of every move ``(starts, goals)`` ``(B, n)`` on the machine ``plant``
    (the other sections from ``config``), one batched solve."""
    from pkmpipe.ald import solve_batch
    from pkmpipe.exceptions import ConvergenceWarning
    from pkmpipe.ocp.problem import make_problem

    cfg = config.replace(machine=plant) if plant != config.machine else config
    problems = [make_problem(cfg, s, g) for s, g in zip(starts, goals, strict=True)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return solve_batch(problems)


def executed_cost(
    starts: np.ndarray, h: np.ndarray, v: np.ndarray, config: Config, plant: Plant
) -> np.ndarray:
    """The cost ``(B,)`` of the plans ``(h, v)`` executed exactly on ``plant``: the decoupling
    law of the plant's own parameters replayed open loop, without noise (the plant then
    follows the plan), its cost integrated along the motion as for every controller
    (:func:`pkmpipe.execution.loop.score`)."""
    from pkmpipe.execution.loop import run_controller, score

    exact = dataclasses.replace(plant, force_noise=0.0, sensor_noise_X=0.0, sensor_noise_Xd=0.0)
    B, N = h.shape
    n, n_act = starts.shape[1], len(plant.tau_max)
    draws = np.zeros((B, N, n_act + 2 * n))
    own = config.replace(machine=plant.machine)
    ex = run_controller(OpenLoop(own, h, v, starts), exact, starts, starts, N, draws, n_act)
    return score(ex, config).cost


def optimum_costs(
    starts: np.ndarray, goals: np.ndarray, config: Config, plant: Plant
) -> tuple[np.ndarray, tuple[str, ...]]:
    """The true-plant ALD optimum of every move, as the controllers' costs are measured
    (:func:`executed_cost`; NaN where ALD did not converge), and ALD's statuses."""
    opt = true_plant_optima(starts, goals, config, plant.machine)
    ok = np.asarray([r.success for r in opt])
    cost = executed_cost(
        starts,
        np.stack([r.trajectory.h for r in opt]),
        np.stack([r.trajectory.v for r in opt]),
        config,
        plant,
    )
    return np.where(ok, cost, np.nan), tuple(r.status.value for r in opt)
