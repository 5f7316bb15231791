"""Execution on an imperfect machine (SPEC §11): the plant, the laws, the controllers, the API.

References computed here, independently of ``pkmpipe.execution``: SciPy's DOP853 on the
plant's ODE in absolute coordinates, the plan's exact rollout (``step_exact`` period by period)
and its forces from ``inverse_dynamics``, the cost integrand integrated by Gauss–Legendre
quadrature along the planned motion, and the step-wise closed loop of
:mod:`pkmpipe.evaluation.rollout` (the model's discrete dynamics).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from pkmpipe.ald import solve_batch
from pkmpipe.config import Config
from pkmpipe.evaluation.rollout import plan_online
from pkmpipe.exceptions import ConfigError
from pkmpipe.execution.baselines import OpenLoop, StepWise
from pkmpipe.execution.controller import ShrinkingHorizon
from pkmpipe.execution.laws import ComputedTorque, Feedforward
from pkmpipe.execution.loop import run_controller, score
from pkmpipe.execution.plant import (
    PeriodNoise,
    Plant,
    advance,
    noise_draws,
    plant_machine,
    scaled_friction,
)
from pkmpipe.execution.run import Nominal, execute_moves
from pkmpipe.machine.dynamics import decoupling_force, forward_dynamics, inverse_dynamics
from pkmpipe.ocp.integrators import step_exact
from pkmpipe.ocp.problem import make_problem

N = 10
CONFIG = Config().with_overrides([f"problem.N={N}"])
#: Three moves (m): x0, y0, xT, yT.
PAIRS = np.array([[-0.5, -1.5, -0.1, -1.3], [0.2, -1.0, 0.5, -1.3], [0.4, -1.6, 0.1, -1.2]])
S, G = PAIRS[:, :2], PAIRS[:, 2:]
N_ACT, n = 2, 2
HEAVY = dataclasses.replace(scaled_friction(CONFIG.machine, 2.0), m_ee=250.0)


@pytest.fixture(scope="module")
def plans():
    """The ALD optima of the three moves on the model (N = 10)."""
    res = solve_batch([make_problem(CONFIG, s, g) for s, g in zip(S, G, strict=True)])
    assert all(r.success for r in res)
    return res


def nominal_of(plans) -> Nominal:
    return Nominal(
        np.stack([r.trajectory.h for r in plans]),
        np.stack([r.trajectory.v for r in plans]),
        ("ald",) * len(plans),
        ("converged",) * len(plans),
        np.array([r.cost for r in plans]),
    )


def zero_draws(B: int = 3) -> np.ndarray:
    return np.zeros((B, N, N_ACT + 2 * n))


def exact_rollout(h: np.ndarray, v: np.ndarray, X0: np.ndarray, Xd0: np.ndarray):
    """States ``(B, M+1, n)`` of the exact step, period by period."""
    X, Xd = [X0], [Xd0]
    for k in range(h.shape[1]):
        a, b = step_exact(X[-1], Xd[-1], v[:, k], h[:, k])
        X.append(a)
        Xd.append(b)
    return np.stack(X, 1), np.stack(Xd, 1)


# --- the plant ---------------------------------------------------------------------------------


def test_one_period_matches_scipy_dop853():
    # PD law of the model on a heavier plant with double friction, from a moving state
    plant = Plant.of(CONFIG, HEAVY)
    X0 = np.array([[0.1, -1.2], [-0.4, -1.5]])
    Xd0 = np.array([[0.05, -0.1], [0.12, 0.03]])
    v = np.array([[-0.2, 0.3], [0.1, -0.4]])
    h = np.array([0.45, 0.3])
    off = np.array([[1e-3, -2e-3], [0.0, 1e-3]])  # the reference starts off the state
    law = ComputedTorque(CONFIG.machine, X0 + off, Xd0, v, 400.0, 40.0)
    out = advance(plant, X0, Xd0, h, law, PeriodNoise.none(2, N_ACT, n))
    assert out.saturation.max() < 1.0
    for b in range(2):
        one = ComputedTorque(
            CONFIG.machine, law.X0[b : b + 1], Xd0[b : b + 1], v[b : b + 1], 400.0, 40.0
        )

        def rhs(t: float, z: np.ndarray, one: ComputedTorque = one) -> np.ndarray:
            X, Xd = z[None, :2], z[None, 2:]
            tau = one.forces(*one.reference(np.array([t])), X, Xd)
            return np.concatenate([Xd[0], forward_dynamics(X, Xd, tau, HEAVY)[0]])

        ref = solve_ivp(
            rhs,
            (0.0, h[b]),
            np.concatenate([X0[b], Xd0[b]]),
            method="DOP853",
            rtol=1e-13,
            atol=1e-15,
        ).y[:, -1]
        np.testing.assert_allclose(out.X[b], ref[:2], rtol=0, atol=1e-11)
        np.testing.assert_allclose(out.Xd[b], ref[2:], rtol=0, atol=1e-10)


def integration_differences(plans, rows: slice) -> list[tuple[float, float, float]]:
    """Largest differences over every sample of the states (m, m/s) and of the cost (relative)
    between the default tolerance and one 1000 times tighter, for the re-planning controller
    and the open loop, on hard cases: double friction, 2% force noise, stiff PD gains, and a heavier EE still (300 kg), so that the re-planning controller
    saturates now and then (the open loop drifts far from its plan)."""
    nom = nominal_of(plans)
    h, v, starts, goals = nom.h[rows], nom.v[rows], S[rows], G[rows]
    draws = noise_draws(5, 3, N, N_ACT, n)[rows]
    base = dataclasses.replace(
        Plant.of(CONFIG, dataclasses.replace(HEAVY, m_ee=300.0)), force_noise=0.02
    )
    assert base.tolerance == CONFIG.execute.tolerance == 1e-12
    fine = dataclasses.replace(base, tolerance=base.tolerance / 1000)
    out = []
    for make in (
        lambda: ShrinkingHorizon(CONFIG, h, v, goals, 2500.0, 100.0),
        lambda: OpenLoop(CONFIG, h, v, starts),
    ):
        a = run_controller(make(), base, starts, goals, N, draws, N_ACT)
        b = run_controller(make(), fine, starts, goals, N, draws, N_ACT)
        assert a.saturation.max() > 1.0 or make().name == "open_loop"
        ca, cb = score(a, CONFIG).cost, score(b, CONFIG).cost
        out.append(
            (
                float(np.abs(a.X - b.X).max()),
                float(np.abs(a.Xd - b.Xd).max()),
                float(np.abs(ca / cb - 1.0).max()),
            )
        )
    return out


def test_integration_error_is_below_1e9_m_against_a_finer_run(plans):
    for dX, dXd, dcost in integration_differences(plans, slice(None)):
        assert dX < 1e-9
        assert dXd < 1e-7
        assert dcost < 1e-7


def test_saturation_clips_at_the_limits_and_is_measured():
    plant = Plant.of(CONFIG)
    X, Xd = np.array([[0.0, -1.2]]), np.zeros((1, 2))
    tmax = np.asarray(CONFIG.limits.tau_max)

    class Twice:
        v = np.zeros((1, 2))

        def reference(self, s):
            return X + 0.0 * s[:, None], Xd + 0.0 * s[:, None]

        def forces(self, Xr, Xdr, X_, Xd_):
            return np.broadcast_to(2.0 * tmax, (1, 2)).copy()

    out = advance(plant, X, Xd, np.array([0.05]), Twice(), PeriodNoise.none(1, N_ACT, n))
    np.testing.assert_allclose(out.tau_start, [tmax])
    np.testing.assert_allclose(out.tau_end, [tmax])
    np.testing.assert_allclose(out.saturation, [2.0])
    # what the plant received is the limit: the motion under the constant limit force
    ref = solve_ivp(
        lambda t, z: np.concatenate(
            [z[2:], forward_dynamics(z[None, :2], z[None, 2:], tmax[None], CONFIG.machine)[0]]
        ),
        (0.0, 0.05),
        np.concatenate([X[0], Xd[0]]),
        method="DOP853",
        rtol=1e-13,
        atol=1e-15,
    ).y[:, -1]
    np.testing.assert_allclose(out.X[0], ref[:2], rtol=0, atol=1e-10)


def test_noise_is_seeded_per_move_and_has_its_spread():
    a, b = noise_draws(3, 5, N, N_ACT, n), noise_draws(3, 2, N, N_ACT, n)
    np.testing.assert_array_equal(a[:2], b)  # move b's noise does not depend on the others
    assert not np.array_equal(noise_draws(4, 2, N, N_ACT, n), b)
    plant = dataclasses.replace(
        Plant.of(CONFIG), force_noise=0.02, sensor_noise_X=1e-5, sensor_noise_Xd=2e-4
    )
    big = noise_draws(0, 2000, N, N_ACT, n).reshape(-1, N_ACT + 2 * n)
    pn = PeriodNoise.of(plant, big, N_ACT)
    assert pn.gain.mean() == pytest.approx(1.0, abs=1e-3)
    assert pn.gain.std() == pytest.approx(0.02, rel=0.02)
    assert pn.error_X.std() == pytest.approx(1e-5, rel=0.02)
    assert pn.error_Xd.std() == pytest.approx(2e-4, rel=0.02)


def test_a_move_runs_the_same_alone_and_in_a_batch(plans):
    nom = nominal_of(plans)
    plant = dataclasses.replace(Plant.of(CONFIG, HEAVY), force_noise=0.02)
    draws = noise_draws(1, 3, N, N_ACT, n)
    batch = run_controller(
        ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 2500.0, 100.0), plant, S, G, N, draws, N_ACT
    )
    one = run_controller(
        ShrinkingHorizon(CONFIG, nom.h[2:], nom.v[2:], G[2:], 2500.0, 100.0),
        plant,
        S[2:],
        G[2:],
        N,
        draws[2:],
        N_ACT,
    )
    np.testing.assert_allclose(one.X[0], batch.X[2], rtol=0, atol=1e-13)


# --- a perfect plant -----------------------------------------------------------------------------


def gauss_cost(res, config: Config) -> float:
    """Eq. 17's integrand integrated along the planned motion (Gauss–Legendre, 40 nodes per
    period): the forces of ``inverse_dynamics`` at the exact states."""
    x, w = np.polynomial.legendre.leggauss(40)
    tr = res.trajectory
    tmax = np.asarray(config.limits.tau_max)
    total = 0.0
    for k, hk in enumerate(tr.h):
        s = 0.5 * hk * (x + 1.0)
        X = tr.X[k] + s[:, None] * tr.Xd[k] + 0.5 * s[:, None] ** 2 * tr.v[k]
        Xd = tr.Xd[k] + s[:, None] * tr.v[k]
        tau = inverse_dynamics(X, Xd, np.broadcast_to(tr.v[k], X.shape), config.machine)
        f = ((tau / tmax) ** 2).sum(-1) + (Xd**2).sum(-1) / config.limits.v_max**2
        total += 0.5 * hk * (w * f).sum() + hk
    return total


def test_a_perfect_plant_executes_the_plan_exactly(plans):
    nom = nominal_of(plans)
    plant = Plant.of(CONFIG)
    Xr, Xdr = exact_rollout(nom.h, nom.v, S, np.zeros_like(S))
    for ctrl in (
        ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 2500.0, 100.0),
        OpenLoop(CONFIG, nom.h, nom.v, S),
    ):
        e = run_controller(ctrl, plant, S, G, N, zero_draws(), N_ACT)
        np.testing.assert_allclose(e.X, Xr, rtol=0, atol=1e-12)
        np.testing.assert_allclose(e.Xd, Xdr, rtol=0, atol=1e-12)
        np.testing.assert_allclose(e.v, nom.v, rtol=0, atol=1e-9)
        for i, r in enumerate(plans):
            np.testing.assert_allclose(e.tau_start[i], r.trajectory.tau_start, atol=1e-8)
            np.testing.assert_allclose(e.tau_end[i], r.trajectory.tau_end, atol=1e-8)
        sc = score(e, CONFIG)
        assert sc.final_position_error.max() < 1e-12
        assert sc.final_speed.max() < 1e-12
        assert (sc.saturated_periods == 0).all()
        for i, r in enumerate(plans):
            # the cost integral along the motion, against Gauss-Legendre on the plan, and
            # against eq. 17's quadrature (ALD's number), which it approximates
            assert sc.cost[i] == pytest.approx(gauss_cost(r, CONFIG), rel=1e-9)
            assert sc.cost[i] == pytest.approx(r.cost, rel=2e-3)


def test_stepwise_on_a_perfect_plant_is_the_closed_loop_of_the_model():
    # a step-wise "planner" whose forces stay inside the limits: a PD law towards the goal

    def planner(inputs: np.ndarray) -> np.ndarray:
        X, Xd, goal = inputs[:, :2], inputs[:, 2:4], inputs[:, 4:6]
        tau = decoupling_force(X, Xd, 0.3 * (goal - X) - 0.9 * Xd, CONFIG.machine)
        return np.column_stack([np.clip(tau, -300.0, 300.0), np.full(len(X), 0.4)])

    ref = plan_online(planner, S, G, CONFIG, inputs="state+goal")
    ctrl = StepWise(CONFIG, planner, G, "state+goal", 2500.0, 100.0)
    e = run_controller(ctrl, Plant.of(CONFIG), S, G, N, zero_draws(), N_ACT)
    np.testing.assert_allclose(e.h, ref.h)
    np.testing.assert_allclose(e.X, ref.X, rtol=0, atol=1e-11)
    np.testing.assert_allclose(e.v, ref.v, rtol=0, atol=1e-10)


# --- the shrinking horizon ------------------------------------------------------------------------


def test_every_replan_reaches_the_goal_at_rest_from_the_measured_state(plans):
    from pkmpipe.ocp.projection import project_to_goal

    nom = nominal_of(plans)
    calls = []

    def recording(h, v, X0, Xd0, goal):
        out = project_to_goal(h, v, X0, Xd0, goal)
        calls.append((h.copy(), np.asarray(out).copy(), X0.copy(), Xd0.copy(), goal.copy()))
        return out

    plant = dataclasses.replace(
        Plant.of(CONFIG, HEAVY), force_noise=0.02, sensor_noise_X=1e-5, sensor_noise_Xd=1e-4
    )
    ctrl = ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 2500.0, 100.0, project=recording)
    e = run_controller(ctrl, plant, S, G, N, noise_draws(2, 3, N, N_ACT, n), N_ACT)
    assert len(calls) == N - 1  # samples 0 … N-2: the last period is the tail
    for k, (h, v, X0, Xd0, goal) in enumerate(calls):
        assert h.shape[1] == N - k
        np.testing.assert_array_equal(h, nom.h[:, k:])  # periods kept, so inside the bounds
        np.testing.assert_allclose(X0, e.X_meas[:, k], rtol=0, atol=0)
        XN, XdN = exact_rollout(h, v, X0, Xd0)
        np.testing.assert_allclose(XN[:, -1], goal, rtol=0, atol=1e-12)
        np.testing.assert_allclose(XdN[:, -1], 0.0, rtol=0, atol=1e-12)
    lim = CONFIG.limits
    assert ((e.h >= lim.h_min) & (e.h <= lim.h_max)).all()
    # the measured state is the true one plus the sensors' error
    assert 0.0 < np.abs(e.X_meas - e.X[:, :-1]).max() < 1e-4


def test_the_tail_tracks_the_last_plan_to_the_goal_at_rest(plans):
    nom = nominal_of(plans)
    for min_free in (2, 3):
        ctrl = ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 2500.0, 100.0, min_free)
        rows = np.arange(3)
        X, Xd = S.copy(), np.zeros_like(S)
        rng = np.random.default_rng(0)
        for k in range(N):
            hk, _, law = ctrl.period(k, rows, X, Xd)
            Xe, Xde = law.reference(hk)
            if k == N - 1:  # the reference of the last period ends at the goal at rest
                np.testing.assert_allclose(Xe, G, rtol=0, atol=1e-12)
                np.testing.assert_allclose(Xde, 0.0, rtol=0, atol=1e-12)
            if k < N - min_free + 1:  # re-planned: anchored on the measured state
                np.testing.assert_array_equal(law.X0, X)
            else:  # the tail: the last plan's state, not the measurement
                assert np.abs(law.X0 - X).max() > 0.0
            # the "plant" ends off the reference: the next sample measures an error
            X, Xd = Xe + rng.normal(0, 1e-5, Xe.shape), Xde + rng.normal(0, 1e-4, Xde.shape)
    with pytest.raises(ValueError, match="min_free"):
        ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 0.0, 0.0, 1)


@pytest.mark.parametrize("ha", [CONFIG.limits.h_min, CONFIG.limits.h_max])
@pytest.mark.parametrize("hb", [CONFIG.limits.h_min, CONFIG.limits.h_max])
def test_the_two_period_projection_is_well_conditioned_at_the_period_bounds(ha, hb):
    # the last re-plan: two periods, four equations, four unknowns: the unique v reaching the
    # goal at rest, against the closed form of the 2x2 system per axis
    from pkmpipe.ocp.projection import project_to_goal

    rng = np.random.default_rng(3)
    h = np.array([[ha, hb]])
    X0, Xd0 = np.array([[0.1, -1.2]]), rng.normal(0.0, 0.05, (1, 2))
    goal = X0 + (ha + hb) * Xd0 + rng.normal(0.0, 1e-4, (1, 2))
    v = project_to_goal(h, np.zeros((1, 2, 2)), X0, Xd0, goal)
    X, Xd = exact_rollout(h, v, X0, Xd0)
    # at rest on the goal to round-off, even with periods 140 times apart
    np.testing.assert_allclose(X[:, -1], goal, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Xd[:, -1], 0.0, rtol=0, atol=1e-12)
    # X_N - X_0 - T Ẋ_0 = (h_a h_b + h_a²/2) v_a + h_b²/2 v_b and -Ẋ_0 = h_a v_a + h_b v_b
    A = np.array([[ha * hb + 0.5 * ha * ha, 0.5 * hb * hb], [ha, hb]])
    rhs = np.stack([goal[0] - X0[0] - (ha + hb) * Xd0[0], -Xd0[0]])
    ref = np.linalg.solve(A, rhs)
    np.testing.assert_allclose(v[0], ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert np.linalg.det(A) == pytest.approx(0.5 * ha * hb * (ha + hb))


def test_the_force_reserve_stretches_periods_within_bounds_and_keeps_the_goal(plans):
    from pkmpipe.ocp.transcription import BatchData, Transcription, rollout

    nom = nominal_of(plans)
    lim = CONFIG.limits
    tmax, tmin = np.asarray(lim.tau_max), np.asarray(lim.tau_min)

    def worst(h, v, X0, Xd0):
        X, Xd = exact_rollout(h, v, X0, Xd0)
        taus = [
            decoupling_force(X[:, :-1], Xd[:, :-1], v, CONFIG.machine),
            decoupling_force(X[:, 1:], Xd[:, 1:], v, CONFIG.machine),
        ]
        return max(np.where(t >= 0, t / tmax, t / tmin).max() for t in taus)

    reserve = 0.3
    before = worst(nom.h, nom.v, S, np.zeros_like(S))
    assert before > 1.0 - reserve  # the optima use more than 70% of a limit somewhere
    ctrl = ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 2500.0, 100.0, reserve=reserve)
    rows = np.arange(3)
    ctrl.period(0, rows, S, np.zeros_like(S))
    h, v = ctrl.h, ctrl.v
    assert (h >= nom.h - 1e-15).all()
    assert (h <= lim.h_max + 1e-15).all()
    assert (h > nom.h).any()
    X, Xd = exact_rollout(h, v, S, np.zeros_like(S))
    np.testing.assert_allclose(X[:, -1], G, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Xd[:, -1], 0.0, rtol=0, atol=1e-12)
    after = worst(h, v, S, np.zeros_like(S))
    assert after < before
    assert after <= (1.0 - reserve) * 1.05  # within the reserve, to a few rounds' accuracy
    # the same rollout as the transcription's, which the controller uses
    Xt, _ = rollout(Transcription(CONFIG, (), False), h, v, BatchData.from_arrays(S, G))
    np.testing.assert_allclose(Xt, X, rtol=0, atol=1e-12)


def test_replanning_brings_a_mismatched_plant_to_the_goal(plans):
    nom = nominal_of(plans)
    plant = Plant.of(CONFIG, HEAVY)
    draws = zero_draws()
    pd = score(
        run_controller(
            ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 2500.0, 100.0), plant, S, G, N, draws, N_ACT
        ),
        CONFIG,
    )
    pure = score(
        run_controller(
            ShrinkingHorizon(CONFIG, nom.h, nom.v, G, 0.0, 0.0), plant, S, G, N, draws, N_ACT
        ),
        CONFIG,
    )
    ol = score(
        run_controller(OpenLoop(CONFIG, nom.h, nom.v, S), plant, S, G, N, draws, N_ACT), CONFIG
    )
    assert pd.final_position_error.max() < 1e-4
    assert pd.final_speed.max() < 1e-3
    assert ol.final_position_error.min() > 1e-2  # the plan alone misses by centimetres
    # the pure law re-plans onto the goal too, but leaves the errors the PD feedback removes
    assert pure.final_position_error.max() < 0.1 * ol.final_position_error.min()
    assert pure.final_position_error.min() > 3 * pd.final_position_error.max()
    assert pure.final_speed.min() > 3 * pd.final_speed.max()


# --- the API, input checks -------------------------------------------------------------------------


def test_execute_moves_reports_every_controller(plans):
    lim = CONFIG.limits

    def planner(inputs: np.ndarray) -> np.ndarray:
        X, Xd = inputs[:, :2], inputs[:, 2:4]
        tau = decoupling_force(X, Xd, -0.9 * Xd, CONFIG.machine)
        return np.column_stack([tau, np.full(len(X), lim.h_max)])

    class Stepwise:
        n_inputs = 4

        @staticmethod
        def predict(inputs: np.ndarray, extrapolate: str = "warn") -> np.ndarray:
            assert extrapolate == "ignore"  # measured off its box on purpose
            return planner(inputs)

    rep = execute_moves(S, G, CONFIG, HEAVY, nominal=nominal_of(plans), stepwise=Stepwise())
    assert list(rep.summaries) == ["replan", "open_loop", "stepwise"]
    assert rep.stepwise_inputs == "state"
    s = rep.summaries["replan"]
    assert s.n_within == 3
    assert (s.tol_position, s.tol_speed) == (1e-4, 1e-3)
    assert rep.summaries["open_loop"].n_within == 0
    # the true-plant optima, their cost integrated along their motion as the controllers'
    heavy = CONFIG.replace(machine=HEAVY)
    opt = solve_batch([make_problem(heavy, s_, g) for s_, g in zip(S, G, strict=True)])
    np.testing.assert_allclose(rep.optimum_cost, [gauss_cost(r, heavy) for r in opt], rtol=1e-9)
    assert 0.99 < s.cost_ratio["median"] < 1.05
    table = rep.samples_table()
    assert table.num_rows == 3 * 3 * N
    assert {
        "traj_id",
        "controller",
        "k",
        "x",
        "y",
        "ax",
        "ay",
        "h",
        "tau1",
        "tau2_end",
        "x_true",
    } <= set(table.column_names)
    rows = table.filter(
        (table.column("controller").to_numpy(zero_copy_only=False) == "replan")
        & (table.column("traj_id").to_numpy() == 1)
    )
    e = rep.executions["replan"]
    np.testing.assert_array_equal(rows.column("ax").to_numpy(), e.v[1, :, 0])
    np.testing.assert_array_equal(rows.column("y").to_numpy(), e.X_meas[1, :, 1])
    np.testing.assert_array_equal(rows.column("h").to_numpy(), e.h[1])
    meta = rep.metadata()
    assert (meta["kp"], meta["kd"]) == (CONFIG.execute.kp, CONFIG.execute.kd)
    assert meta["plant_machine"]["m_ee"] == 250.0
    assert meta["moves"][0]["replan"]["final_position_error"] == pytest.approx(
        float(rep.scores["replan"].final_position_error[0])
    )


@pytest.mark.parametrize(
    ("item", "match"),
    [
        ("machine.m_ee=-5", r"--plant-set machine\.m_ee=-5: machine\.m_ee = -5\.0 .* > 0"),
        ("machine.mass=250", r"unknown key machine\.mass"),
        ("limits.T_max=5", r"only machine\.\* keys .* 'limits'"),
        ("machine.F_c=-1", r"machine\.F_c = -1\.0 .* >= 0"),
        ("m_ee=250", r"expected section\.key=value"),
    ],
)
def test_bad_plant_settings_are_one_line_errors(item, match):
    with pytest.raises(ConfigError, match=match) as err:
        plant_machine(CONFIG, [item])
    assert "\n" not in str(err.value)


def test_plant_settings_apply_and_noise_is_bounded():
    m = plant_machine(CONFIG, ["machine.m_ee=250", "machine.F_v=300"])
    assert (m.m_ee, m.F_v, m.F_c) == (250.0, 300.0, CONFIG.machine.F_c)
    for bad in ("0.7", "-0.1"):
        with pytest.raises(ConfigError, match=r"execute\.force_noise = .* \[0, 0\.5\]"):
            CONFIG.with_overrides([f"execute.force_noise={bad}"])
    for bad in ("nan", "inf"):
        with pytest.raises(ConfigError, match=rf"execute\.force_noise = {bad} .* finite"):
            CONFIG.with_overrides([f"execute.force_noise={bad}"])
    with pytest.raises(ConfigError, match=r"execute\.force_reserve = 1\.0 .* \[0, 1\)"):
        CONFIG.with_overrides(["execute.force_reserve=1.0"])
    with pytest.raises(ConfigError, match=r"execute\.min_free = 1"):
        CONFIG.with_overrides(["execute.min_free=1"])
    assert math.isclose(CONFIG.with_overrides(["execute.force_noise=0.5"]).execute.force_noise, 0.5)


def test_moves_outside_the_workspace_are_refused(plans):
    with pytest.raises(ConfigError, match=r"move 1: goal = \(0\.9, -1\.0\) is outside"):
        execute_moves(
            S[:2],
            [[0.0, -1.0], [0.9, -1.0]],
            CONFIG,
            nominal=nominal_of(plans),
            controllers=("open_loop",),
            optimum=False,
        )
    with pytest.raises(ConfigError, match="controllers"):
        execute_moves(S, G, CONFIG, nominal=nominal_of(plans), controllers=("pid",))


def test_feedforward_is_the_decoupling_law_along_the_reference():
    X0, Xd0, v = np.array([[0.1, -1.2]]), np.array([[0.1, 0.0]]), np.array([[0.2, -0.1]])
    law = Feedforward(CONFIG.machine, X0, Xd0, v)
    s = np.array([0.3])
    Xr = X0 + 0.3 * Xd0 + 0.045 * v
    np.testing.assert_allclose(
        law.forces(*law.reference(s), X0 * 0, X0 * 0),
        decoupling_force(Xr, Xd0 + 0.3 * v, v, CONFIG.machine),
    )
