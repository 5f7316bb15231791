"""Closed-loop online planning (pkmpipe.evaluation.rollout).

Hand-checked cases: replaying an ALD optimum's forces and periods lands on its goal to
round-off, with the accelerations recovered by forward dynamics equal to the optimum's; zero
force at rest stays put; one constant-force step from rest worked out from the SPEC's formulas
(M, J written out here, not taken from the package). Failure paths: divergence is flagged
without warnings, bad shapes and input kinds are refused.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from pkmpipe.config import Config
from pkmpipe.evaluation.rollout import (
    ROLLOUT_KINDS,
    acceleration_for_force,
    closed_loop,
    closed_loop_batch,
    plan_online,
)
from pkmpipe.exceptions import ConfigError
from pkmpipe.machine import decoupling_force
from pkmpipe.ocp.problem import make_problem
from pkmpipe.result import PlanResult

START, GOAL = (-0.3, -1.2), (0.25, -1.45)


def small(config: Config, N: int = 10) -> Config:
    return config.replace(problem=dataclasses.replace(config.problem, N=N))


@pytest.fixture(scope="module")
def optimum() -> tuple[Config, PlanResult]:
    """An ALD solution of a short move (N = 10). Whatever its status, ALD attains the final
    state at every iterate (SPEC §5), so a replay must land on the goal."""
    from pkmpipe.ald import solve
    from pkmpipe.exceptions import ConvergenceWarning

    cfg = small(Config())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        result = solve(make_problem(cfg, START, GOAL))
    assert result.violations["final_state"] < 1e-10
    return cfg, result


def replayer(result: PlanResult, seen: list[np.ndarray] | None = None):  # type: ignore[no-untyped-def]
    """A planner that returns the optimum's (tau_k^-, h_k) at its k-th call, whatever the state."""
    tr = result.trajectory
    calls = [0]

    def planner(inputs: np.ndarray) -> np.ndarray:
        k = calls[0]
        calls[0] += 1
        if seen is not None:
            seen.append(np.array(inputs))
        return np.tile([*tr.tau_start[k], tr.h[k]], (inputs.shape[0], 1))

    return planner


def test_replaying_the_optimum_lands_on_its_goal(optimum: tuple[Config, PlanResult]) -> None:
    cfg, res = optimum
    tr = res.trajectory
    ro = closed_loop(replayer(res), START, GOAL, cfg)
    assert not ro.diverged
    assert ro.final_position_error < 1e-10
    assert ro.final_speed < 1e-10
    # the decoupled system holds v: forward dynamics of tau_k^- at X_k recovers the optimum's v_k
    v = acceleration_for_force(tr.X[:-1], tr.Xd[:-1], tr.tau_start, cfg.machine)
    np.testing.assert_allclose(v, tr.v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ro.trajectory.v, tr.v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ro.trajectory.X, tr.X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ro.trajectory.Xd, tr.Xd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ro.trajectory.tau_start, tr.tau_start, rtol=0, atol=1e-8)
    np.testing.assert_allclose(ro.trajectory.tau_end, tr.tau_end, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(ro.trajectory.h, tr.h)
    # scored as the solver scores it: same cost terms, no violation
    assert ro.cost == pytest.approx(res.cost, rel=1e-12)
    assert ro.cost_energy == pytest.approx(res.cost_energy, rel=1e-12)
    assert ro.cost_kinetic == pytest.approx(res.cost_kinetic, rel=1e-12)
    assert ro.travel_time == pytest.approx(res.travel_time, rel=1e-15)
    for kind in ROLLOUT_KINDS:
        assert ro.violations[kind] == pytest.approx(res.violations[kind], abs=1e-12), kind
    assert ro.h_clipped == 0


def test_goal_conditioned_inputs(optimum: tuple[Config, PlanResult]) -> None:
    cfg, res = optimum
    seen: list[np.ndarray] = []
    ro = closed_loop(replayer(res, seen), START, GOAL, cfg, inputs="state+goal")
    assert ro.final_position_error < 1e-10
    assert len(seen) == cfg.problem.N
    for k, inp in enumerate(seen):
        assert inp.shape == (1, 6)
        np.testing.assert_allclose(inp[0, :2], res.trajectory.X[k], atol=1e-12)
        np.testing.assert_allclose(inp[0, 2:4], res.trajectory.Xd[k], atol=1e-12)
        np.testing.assert_array_equal(inp[0, 4:], GOAL)
    seen.clear()
    closed_loop(replayer(res, seen), START, GOAL, cfg, inputs="state")
    assert all(inp.shape == (1, 4) for inp in seen)


def test_zero_force_at_rest_stays_put() -> None:
    cfg = small(Config(), 4)
    ro = closed_loop(lambda x: np.tile([0.0, 0.0, 0.5], (x.shape[0], 1)), START, GOAL, cfg)
    # at rest: no friction (atan(0) = 0), no Coriolis, no gravity -> no motion
    np.testing.assert_array_equal(ro.trajectory.X, np.tile(START, (5, 1)))
    assert ro.final_position_error == pytest.approx(math.dist(START, GOAL), rel=1e-15)
    assert ro.final_speed == 0.0
    assert ro.cost_energy == 0.0
    assert ro.cost_kinetic == 0.0
    assert ro.cost_time == pytest.approx(4 * 0.5)
    assert ro.cost == pytest.approx(2.0)
    assert ro.max_violation == 0.0


def test_one_constant_force_step_by_hand() -> None:
    cfg = small(Config(), 2)
    m = cfg.machine
    tau, h = np.array([300.0, -200.0]), 0.4
    ro = closed_loop(lambda x: np.tile([*tau, h], (x.shape[0], 1)), START, GOAL, cfg)
    # SPEC §1-2 by hand: at rest F = M Ẍ and tau = J^{-T} F, so Ẍ = M^{-1} Jᵀ tau
    x = START[0]
    a1, a2 = x + m.r - m.R, x - m.r + m.R
    s1, s2 = math.sqrt(m.L**2 - a1**2), math.sqrt(m.L**2 - a2**2)
    p, q = -a1 / s1, -a2 / s2
    J = np.array([[p, 1.0], [q, 1.0]])
    M = np.array(
        [
            [
                m.m_ee + 2 * m.m_leg / 3 + (m.m_s + m.m_leg / 3) * (p * p + q * q),
                (m.m_s + m.m_leg / 2) * (p + q),
            ],
            [(m.m_s + m.m_leg / 2) * (p + q), m.m_ee + 2 * m.m_s + 2 * m.m_leg],
        ]
    )
    acc = np.linalg.solve(M, J.T @ tau)
    np.testing.assert_allclose(ro.trajectory.v[0], acc, rtol=1e-12)
    np.testing.assert_allclose(ro.trajectory.X[1], np.array(START) + 0.5 * h * h * acc, rtol=1e-12)
    np.testing.assert_allclose(ro.trajectory.Xd[1], h * acc, rtol=1e-12)
    np.testing.assert_allclose(ro.trajectory.tau_start[0], tau, rtol=1e-10)


def test_periods_are_clipped_and_counted() -> None:
    cfg = small(Config(), 4)
    lim = cfg.limits
    hs = iter([5.0, 1e-6, 0.3, -1.0])
    ro = closed_loop(lambda x: np.array([[0.0, 0.0, next(hs)]]), START, GOAL, cfg)
    np.testing.assert_array_equal(ro.trajectory.h, [lim.h_max, lim.h_min, 0.3, lim.h_min])
    assert ro.h_clipped == 3
    np.testing.assert_array_equal(ro.predicted[:, 2], [5.0, 1e-6, 0.3, -1.0])


def test_batch_equals_one_by_one(optimum: tuple[Config, PlanResult]) -> None:
    cfg, _ = optimum

    def planner(x: np.ndarray) -> np.ndarray:  # a smooth state feedback towards (0, -1.3)
        return np.column_stack(
            [
                -800 * (x[:, 0] - 0.0) - 2000 * x[:, 2],
                -900 * (x[:, 1] + 1.3) - 2500 * x[:, 3],
                0.3 + 0.1 * np.tanh(x[:, 0]),
            ]
        )

    starts = np.array([START, (0.5, -0.9), (-0.6, -1.6)])
    goals = np.array([GOAL, (0.0, -1.3), (0.1, -1.0)])
    batch = closed_loop_batch(planner, starts, goals, cfg)
    for i, ro in enumerate(batch):
        one = closed_loop(planner, starts[i], goals[i], cfg)
        np.testing.assert_allclose(ro.trajectory.X, one.trajectory.X, rtol=0, atol=1e-14)
        assert ro.cost == pytest.approx(one.cost, rel=1e-13)
        assert ro.final_position_error == pytest.approx(one.final_position_error, abs=1e-14)
        assert ro.max_violation == pytest.approx(one.max_violation, abs=1e-14)
    plan = plan_online(planner, starts, goals, cfg)
    np.testing.assert_allclose(plan.X[:, -1], [r.trajectory.X[-1] for r in batch], atol=1e-13)


def test_divergence_is_flagged_without_warnings() -> None:
    cfg = small(Config(), 10)

    def wild(x: np.ndarray) -> np.ndarray:  # pushes out of reach on the left, idles on the right
        out = np.tile([0.0, 0.0, 0.2], (x.shape[0], 1))
        out[x[:, 0] < 0.0, :2] = [5e4, -5e4]
        return out

    starts = np.array([START, (0.5, -0.9)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ro = closed_loop_batch(wild, starts, np.array([GOAL, GOAL]), cfg)
    assert ro[0].diverged
    assert not ro[1].diverged
    assert math.isnan(ro[0].final_position_error)
    assert math.isnan(ro[0].cost)
    assert np.isfinite(ro[1].cost)
    s = ro[0].summary()
    assert s["diverged"] is True


def test_non_finite_planner_output_diverges() -> None:
    cfg = small(Config(), 3)
    ro = closed_loop(lambda x: np.array([[np.nan, 0.0, 0.2]]), START, GOAL, cfg)
    assert ro.diverged


def test_decoupling_law_applies_the_force_with_contact(rng: np.random.Generator) -> None:
    machine = dataclasses.replace(
        Config().machine, C_v=(40.0, 25.0), C_d=(10.0, 5.0), C_dec=(0.5, 0.2)
    )
    X = np.column_stack([rng.uniform(-0.8, 0.8, 50), rng.uniform(-1.72, -0.72, 50)])
    Xd = rng.uniform(-0.2, 0.2, (50, 2))
    tau = rng.uniform(-600, 600, (50, 2))
    v = acceleration_for_force(X, Xd, tau, machine)
    np.testing.assert_allclose(decoupling_force(X, Xd, v, machine), tau, rtol=1e-10, atol=1e-8)


def test_bad_arguments_are_refused() -> None:
    cfg = small(Config(), 3)
    with pytest.raises(ConfigError, match="inputs = 'goal' is not allowed"):
        closed_loop(lambda x: x, START, GOAL, cfg, inputs="goal")
    with pytest.raises(ConfigError, match=r"returned shape \(1, 2\)"):
        closed_loop(lambda x: np.zeros((1, 2)), START, GOAL, cfg)
    with pytest.raises(ConfigError, match="same shape"):
        closed_loop_batch(lambda x: x, np.zeros((2, 2)), np.zeros((3, 2)), cfg)
