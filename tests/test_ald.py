"""ALD (SPEC §5) against an independent solver, and on the paper's cases (SPEC §4).

Reference: ``tests/reference_slsqp.py``, the SPEC §4 problem written again in numpy (its own
machine model, rollout and constraints) and solved by SciPy's SLSQP. Every constraint of an
ALD result is re-checked here from its ``(h, v)`` with an independent rollout and
``pkmpipe.machine.inverse_dynamics``, never from what the solver reports.

Cost: the eleven reference cases (the paper case and ten moves drawn by SPEC §6's rule from
the data set's seed) are solved in one ``solve_batch`` call, and once each by the cold-started
reference (module fixtures). ALD must converge, agree in cost to ``REL``, meet every constraint,
and SLSQP started at ALD's optimum must find nothing better.
"""

from __future__ import annotations

import math
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from pkmpipe.ald import solve, solve_batch
from pkmpipe.config import Config
from pkmpipe.exceptions import ConvergenceWarning
from pkmpipe.machine import condition_number, inverse_dynamics
from pkmpipe.ocp.problem import (
    CIRCLE_START,
    PAPER_PASSAGES,
    circle_passages,
    make_problem,
)
from pkmpipe.result import PlanResult, Status

sys.path.insert(0, str(Path(__file__).parent))
import reference_slsqp as ref

#: Relative cost agreement with the reference (SPEC §4: the optimum is unique to about 1e-3).
REL = 1e-3
#: Scaled constraint tolerance for ALD results (its eta* is 1e-7 on scaled constraints).
TOL = 1e-6
#: Passages (m): ALD's passage constraint is ``(|d|² - tol²) / (2 tol) ≈ |d| - tol`` in metres.
PASS_TOL = 1e-6
#: Final state: attained by projection at every iterate.
FINAL_TOL = 1e-9
#: Random moves: the data set's own seed and rule (SPEC §6).
SEED = 2024
N_RANDOM = 10


def draw_pairs(n: int, seed: int, cfg: Config) -> list[tuple[float, float, float, float]]:
    """SPEC §6, written out: ``default_rng(seed)``, draws ``x0, y0, xT, yT`` uniform in the box,
    a pair closer than 0.2 m redrawn whole."""
    ws = cfg.workspace
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        x0 = rng.uniform(ws.x_min, ws.x_max)
        y0 = rng.uniform(ws.y_min, ws.y_max)
        xT = rng.uniform(ws.x_min, ws.x_max)
        yT = rng.uniform(ws.y_min, ws.y_max)
        if math.hypot(xT - x0, yT - y0) >= 0.2:
            out.append((x0, y0, xT, yT))
    return out


def _solve_quiet(problems) -> list[PlanResult]:
    """``solve_batch`` with its convergence warnings recorded (each test checks the status)."""
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always", ConvergenceWarning)
        return solve_batch(problems)


def _reference(*args, **kwargs) -> ref.SlsqpResult:
    # some moves need ~2000 SLSQP iterations; the reference stops early once flat and feasible
    kwargs.setdefault("maxiter", 3000)
    # SLSQP may probe points out of the legs' reach (NaN, RuntimeWarning); it recovers
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)
        return ref.solve_slsqp(*args, **kwargs)


# --- independent checks of a result -------------------------------------------------------


def rollout(X0, h, v):
    """Exact discrete dynamics from rest: ``X+ = X + h Ẋ + h² v / 2``, ``Ẋ+ = Ẋ + h v``."""
    X, Xd = [np.asarray(X0, float)], [np.zeros(2)]
    for hk, vk in zip(h, v, strict=True):
        X.append(X[-1] + hk * Xd[-1] + 0.5 * hk * hk * vk)
        Xd.append(Xd[-1] + hk * vk)
    return np.array(X), np.array(Xd)


def check_constraints(result: PlanResult, problem, tol: float = TOL) -> dict[str, float]:
    """Every SPEC §4 constraint, from ``(h, v)`` only; returns the scaled violations."""
    cfg = problem.config
    lim, ws, m = cfg.limits, cfg.workspace, cfg.machine
    h, v = np.asarray(result.trajectory.h), np.asarray(result.trajectory.v)
    N = cfg.problem.N
    assert h.shape == (N,)
    assert v.shape == (N, 2)
    X, Xd = rollout(problem.start, h, v)
    # the reported states are those of the dynamics
    np.testing.assert_allclose(result.trajectory.X, X, rtol=0, atol=1e-12)
    np.testing.assert_allclose(result.trajectory.Xd, Xd, rtol=0, atol=1e-12)
    tau_m = inverse_dynamics(X[:-1], Xd[:-1], v, m)
    tau_p = inverse_dynamics(X[1:], Xd[1:], v, m)
    np.testing.assert_allclose(result.trajectory.tau_start, tau_m, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(result.trajectory.tau_end, tau_p, rtol=1e-10, atol=1e-8)
    tau = np.concatenate([tau_m, tau_p])
    tmax, tmin = np.array(lim.tau_max), np.array(lim.tau_min)
    kappa = condition_number(X[:, 0], m)
    if problem.energy_only:
        h_lo = h_hi = lim.T_max / N
    else:
        h_lo, h_hi = lim.h_min, lim.h_max
    viol = {
        "force": float(max(((tau - tmax) / tmax).max(), ((tmin - tau) / -tmin).max())),
        "velocity": float(np.abs(Xd).max() / lim.v_max - 1.0),
        "acceleration": float(np.abs(v).max() / lim.a_max - 1.0),
        "workspace": float(
            max(
                (X[:, 0] - ws.x_max).max(),
                (ws.x_min - X[:, 0]).max(),
                (X[:, 1] - ws.y_max).max(),
                (ws.y_min - X[:, 1]).max(),
            )
        ),
        "conditioning": float(max((kappa / lim.kappa_max - 1).max(), (1 - kappa).max())),
        "travel_time": float(h.sum() / lim.T_max - 1.0),
        "period": float(max(h_lo - h.min(), h.max() - h_hi)),
    }
    for kind, value in viol.items():
        assert value <= tol, (kind, value)
    assert np.abs(X[-1] - np.array(problem.goal)).max() <= FINAL_TOL
    assert np.abs(Xd[-1]).max() <= FINAL_TOL
    if problem.passages:
        err = np.hypot(*(X[list(problem.passage_indices)] - np.array(problem.passages)).T)
        assert err.max() <= lim.tol_pass + PASS_TOL, err
        np.testing.assert_allclose(result.passage_errors, err, rtol=0, atol=1e-12)
    return viol


def reference_cost(result: PlanResult, problem) -> float:
    """Criterion (17) of ALD's ``(h, v)`` computed by the reference's own numpy model."""
    cfg = problem.config
    lim, c = cfg.limits, cfg.cost
    h = np.asarray(result.trajectory.h)[None]
    v = np.asarray(result.trajectory.v)[None]
    X, Xd = ref.rollout(h, v, np.asarray(problem.start), np.zeros(2))
    tm = ref.forces(cfg, X[:, :-1], Xd[:, :-1], v)
    tp = ref.forces(cfg, X[:, 1:], Xd[:, 1:], v)
    tmax = np.asarray(lim.tau_max)
    e = 0.5 * h * (((tm / tmax) ** 2).sum(-1) + ((tp / tmax) ** 2).sum(-1))
    x0 = Xd[:, :-1]
    kin = (h * (x0**2).sum(-1) + h**2 * (x0 * v).sum(-1) + h**3 * (v**2).sum(-1) / 3).sum()
    w_t = 0.0 if problem.energy_only else c.w_t
    return float(c.w_e * e.sum() + c.w_v * kin / lim.v_max**2 + w_t * h.sum())


# --- the eleven reference cases, in one batch ------------------------------------------------


@pytest.fixture(scope="module")
def cases():
    cfg = Config()
    problems = [make_problem(cfg)] + [
        make_problem(cfg, (x0, y0), (xT, yT)) for x0, y0, xT, yT in draw_pairs(N_RANDOM, SEED, cfg)
    ]
    return problems, _solve_quiet(problems)


CASE_IDS = ["paper"] + [f"random{i}" for i in range(N_RANDOM)]


@pytest.mark.parametrize("i", range(1 + N_RANDOM), ids=CASE_IDS)
def test_reference_case_converges_and_is_feasible(cases, i):
    problems, results = cases
    res = results[i]
    assert res.status is Status.CONVERGED, (res.status, res.kkt_residual, res.violations)
    assert res.success
    check_constraints(res, problems[i])
    assert res.max_violation <= TOL
    # the reported cost terms add up and match the reference's own evaluation of (h, v)
    assert res.cost == pytest.approx(res.cost_energy + res.cost_kinetic + res.cost_time, rel=1e-14)
    assert res.cost_time == pytest.approx(res.travel_time, rel=1e-14)
    assert res.cost == pytest.approx(reference_cost(res, problems[i]), rel=1e-10)


@pytest.fixture(scope="module")
def references(cases):
    problems, _ = cases
    return [_reference(p.config, p.start, p.goal) for p in problems]


def assert_same_cost(res: PlanResult, r: ref.SlsqpResult, what: str) -> None:
    assert r.max_violation <= 1e-6, f"{what}: the reference itself failed ({r.message})"
    rel = (res.cost - r.cost) / r.cost
    assert rel <= REL, (
        f"{what}: SLSQP found a LOWER cost {r.cost:.7f} than ALD {res.cost:.7f} (rel {rel:.1e}, "
        f"reference violation {r.max_violation:.1e}, T {r.travel_time:.4f} vs {res.travel_time:.4f})"
    )
    assert rel >= -REL, f"{what}: ALD {res.cost:.7f} far below the reference {r.cost:.7f}"


@pytest.mark.parametrize("i", range(1 + N_RANDOM), ids=CASE_IDS)
def test_ald_matches_the_reference(cases, references, i):
    problems, results = cases
    p = problems[i]
    assert_same_cost(results[i], references[i], f"move {p.start} -> {p.goal}")


@pytest.mark.parametrize("i", range(1 + N_RANDOM), ids=CASE_IDS)
def test_reference_cannot_improve_on_ald(cases, i):
    """SLSQP started at the ALD optimum: any descent it finds beyond REL is an ALD failure."""
    problems, results = cases
    p, res = problems[i], results[i]
    r = _reference(p.config, p.start, p.goal, x0=(res.trajectory.h, res.trajectory.v), maxiter=50)
    assert r.cost >= res.cost * (1 - REL), (
        f"SLSQP lowered the ALD cost {res.cost:.6f} to {r.cost:.6f} "
        f"(violation {r.max_violation:.1e}) from {p.start} to {p.goal}"
    )


@pytest.mark.slow
def test_ald_matches_the_reference_on_more_moves():
    """Thirty further moves of the same draw (pairs 11-40 of the data set's seed)."""
    cfg = Config()
    pairs = draw_pairs(N_RANDOM + 30, SEED, cfg)[N_RANDOM:]
    problems = [make_problem(cfg, (a, b), (c, d)) for a, b, c, d in pairs]
    results = _solve_quiet(problems)
    failures = []
    for p, res in zip(problems, results, strict=True):
        try:
            assert res.status is Status.CONVERGED, (res.status, res.kkt_residual)
            check_constraints(res, p)
            assert_same_cost(res, _reference(cfg, p.start, p.goal), f"{p.start} -> {p.goal}")
        except AssertionError as e:
            failures.append(str(e).splitlines()[0])
    assert not failures, failures


# --- the paper's other cases ---------------------------------------------------------------


@pytest.fixture(scope="module")
def energy_only():
    p = make_problem(Config(), energy_only=True)
    return p, _solve_quiet([p])[0]


def test_energy_only_case(energy_only):
    p, res = energy_only
    assert res.status is Status.CONVERGED, (res.status, res.kkt_residual)
    check_constraints(res, p)
    np.testing.assert_allclose(res.trajectory.h, 0.5, rtol=0, atol=0)
    assert res.cost_time == 0.0
    assert res.cost == pytest.approx(reference_cost(res, p), rel=1e-10)


def test_energy_only_matches_reference(energy_only):
    p, res = energy_only
    assert_same_cost(res, _reference(p.config, p.start, p.goal, energy_only=True), "energy-only")


def test_time_energy_is_faster_than_energy_only(cases, energy_only):
    paper = cases[1][0]
    _, eo = energy_only
    assert paper.success
    assert eo.success
    assert eo.travel_time == pytest.approx(10.0, rel=1e-12)  # T_max
    assert paper.travel_time < eo.travel_time


def test_mass_250_case():
    cfg = Config().with_overrides(["machine.m_ee=250"])
    assert cfg.machine.m_ee == 250.0
    p = make_problem(cfg)
    (res,) = _solve_quiet([p])
    assert res.status is Status.CONVERGED, (res.status, res.kkt_residual)
    check_constraints(res, p)
    assert res.cost == pytest.approx(reference_cost(res, p), rel=1e-10)
    assert_same_cost(res, _reference(cfg, p.start, p.goal), "m_ee = 250")


def test_passage_case():
    p = make_problem(Config(), passages=PAPER_PASSAGES)
    assert p.passage_indices == (7, 12, 14)
    (res,) = _solve_quiet([p])
    assert res.status is Status.CONVERGED, (res.status, res.kkt_residual, res.violations)
    check_constraints(res, p)
    assert res.passage_errors.shape == (3,)
    assert res.cost == pytest.approx(reference_cost(res, p), rel=1e-10)
    r = _reference(p.config, p.start, p.goal, p.passages, p.passage_indices)
    assert_same_cost(res, r, "passages")


def test_circle_case():
    cfg = Config()
    pts, idx = circle_passages(cfg.problem.N)
    p = make_problem(cfg, CIRCLE_START, CIRCLE_START, pts, idx)
    (res,) = _solve_quiet([p])
    assert res.status is Status.CONVERGED, (res.status, res.kkt_residual, res.violations)
    check_constraints(res, p)
    assert res.passage_errors.shape == (19,)
    assert res.cost == pytest.approx(reference_cost(res, p), rel=1e-10)
    r = _reference(cfg, p.start, p.goal, p.passages, p.passage_indices)
    assert_same_cost(res, r, "circle")


# --- failure is data, not an exception -------------------------------------------------------


@pytest.fixture(scope="module")
def infeasible():
    p = make_problem(Config().with_overrides(["limits.T_max=2"]))
    with pytest.warns(ConvergenceWarning, match="infeasible"):
        (res,) = solve_batch([p])
    return p, res


def test_infeasible_problem_returns_a_status(infeasible):
    p, res = infeasible
    assert res.status is Status.INFEASIBLE
    assert not res.success
    assert res.message == "no feasible point found: constraints stay violated as the penalty grows"
    # the paper move needs at least 1.4 m / 0.2 m/s = 7 s along x: T_max = 2 s cannot hold
    # together with the speed limit; the result says which constraints it breaks
    assert res.max_violation > 1e-3
    assert res.violations["travel_time"] > 0 or res.violations["velocity"] > 0
    assert res.max_violation == pytest.approx(max(res.violations.values()), rel=1e-12)
    # still a trajectory to the goal (the final state is kept by projection)
    assert res.violations["final_state"] <= FINAL_TOL
    X, Xd = rollout(p.start, res.trajectory.h, res.trajectory.v)
    assert np.abs(X[-1] - np.array(p.goal)).max() <= FINAL_TOL
    # independent measure of the same violations
    lim = p.config.limits
    assert res.violations["travel_time"] == pytest.approx(
        max(0.0, res.trajectory.h.sum() / lim.T_max - 1.0), abs=1e-12
    )
    assert res.violations["velocity"] == pytest.approx(
        max(0.0, np.abs(Xd[1:-1]).max() / lim.v_max - 1.0), abs=1e-9
    )


def test_infeasible_result_is_the_least_violating_iterate(infeasible):
    _, res = infeasible
    assert res.history
    per_outer = [max(r.eq_precision, r.ineq_precision) for r in res.history]
    assert res.max_violation <= min(per_outer) * (1 + 1e-9) + 1e-12


# --- batches -----------------------------------------------------------------------------------


def test_result_does_not_depend_on_the_batch(cases):
    problems, results = cases
    i = 1 + int(np.argmin([r.n_inner for r in results[1:]]))  # the cheapest random move
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always", ConvergenceWarning)
        alone = solve(problems[i])
    three = _solve_quiet([problems[(i % N_RANDOM) + 1], problems[i], problems[0]])[1]
    for other in (alone, three):
        assert other.status is results[i].status
        np.testing.assert_allclose(other.trajectory.h, results[i].trajectory.h, rtol=0, atol=1e-9)
        np.testing.assert_allclose(other.trajectory.v, results[i].trajectory.v, rtol=0, atol=1e-9)


def test_solve_batch_keeps_the_order_across_structures():
    cfg = Config()
    a = make_problem(cfg, (0.0, -1.0), (0.3, -1.2))
    b = make_problem(cfg, (0.0, -1.0), (0.3, -1.2), energy_only=True)
    results = _solve_quiet([b, a])
    assert np.all(results[0].trajectory.h == 0.5)
    assert not np.all(results[1].trajectory.h == 0.5)
    assert results[1].cost_time > 0
    assert results[0].cost_time == 0


def test_result_carries_the_table_ii_history(cases):
    _, results = cases
    res = results[0]
    assert len(res.history) == res.n_outer >= 1
    assert sum(r.inner_iterations for r in res.history) == res.n_inner
    assert [r.outer for r in res.history] == list(range(1, res.n_outer + 1))
    cpu = [r.cpu_seconds for r in res.history]
    assert cpu == sorted(cpu)
    last = res.history[-1]
    assert last.cost == pytest.approx(res.cost, rel=1e-12)
    assert last.travel_time == pytest.approx(res.travel_time, rel=1e-12)
    summary = res.summary()
    assert summary["status"] == "converged"
    assert set(summary["violations"]) >= {"force", "velocity", "workspace", "final_state"}
    # SPEC §4: report which constraints are active (the paper case binds h_max or forces)
    assert sum(res.active.values()) > 0


def test_the_generic_period_derivatives_give_the_same_solutions(monkeypatch):
    """ALD with the automatic-differentiation fallback (what a machine without closed-form
    period derivatives gets) follows the biglide's fast path to round-off."""
    from pkmpipe.machine.biglide import Biglide

    cfg = Config()
    problems = [make_problem(cfg), make_problem(cfg, (0.3, -0.9), (-0.5, -1.5))]
    fast = solve_batch(problems)
    monkeypatch.setattr(Biglide, "period_derivatives", lambda self: None)
    generic = solve_batch(problems)
    for a, b in zip(fast, generic, strict=True):
        assert b.status is Status.CONVERGED
        assert (a.n_outer, a.n_inner) == (b.n_outer, b.n_inner)
        np.testing.assert_allclose(b.trajectory.h, a.trajectory.h, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.trajectory.v, a.trajectory.v, rtol=0, atol=1e-9)
        assert abs(b.cost - a.cost) <= 1e-12 * a.cost
