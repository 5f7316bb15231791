"""ALD's warm start (SPEC §10 stage 4) and its multiplier estimates.

Checks: the cold path is untouched by the new argument (bit for bit); a warm start at the
optimum stays there; a warm start from a perturbed optimum reaches the same optimum with fewer
inner iterations than the cold start; the least-squares multipliers satisfy the KKT
stationarity that zero multipliers violate; bad warm starts are refused with a message naming
the argument.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from pkmpipe.ald import solve, solve_batch
from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError, ConvergenceWarning
from pkmpipe.ocp.multipliers import kkt_multipliers
from pkmpipe.ocp.problem import make_problem
from pkmpipe.ocp.projection import final_state_jacobian
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription, evaluate

MOVES = [((-0.7, -1.1), (0.7, -1.6)), ((0.3, -0.9), (-0.4, -1.3)), ((-0.2, -1.5), (0.5, -1.0))]
#: A long horizontal move: the velocity limit binds on its cruise.
LONG = ((-0.75, -1.2), (0.75, -1.25))


def _quiet(fn, *a, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return fn(*a, **kw)


@pytest.fixture(scope="module")
def cold():
    cfg = Config()
    problems = [make_problem(cfg, s, g) for s, g in MOVES]
    return problems, _quiet(solve_batch, problems)


def _same(a, b):
    assert a.status is b.status
    assert np.array_equal(a.trajectory.h, b.trajectory.h)
    assert np.array_equal(a.trajectory.v, b.trajectory.v)
    assert a.cost == b.cost
    assert a.n_inner == b.n_inner
    assert a.n_outer == b.n_outer


def test_no_warm_start_is_the_cold_start(cold):
    problems, results = cold
    again = _quiet(solve_batch, problems, warm_start=[None] * len(problems))
    for a, b in zip(results, again, strict=True):
        _same(a, b)
    _same(_quiet(solve, problems[0], warm_start=None), _quiet(solve, problems[0]))


def test_warm_start_at_the_optimum_stays_there(cold):
    problems, results = cold
    warm = _quiet(
        solve_batch, problems, warm_start=[(r.trajectory.h, r.trajectory.v) for r in results]
    )
    for w, c in zip(warm, results, strict=True):
        assert w.success
        assert w.n_outer == 1
        assert w.n_inner <= 1
        assert w.cost == pytest.approx(c.cost, rel=1e-12)
        np.testing.assert_allclose(w.trajectory.h, c.trajectory.h, atol=1e-9)


def test_warm_start_from_a_perturbed_optimum_is_cheaper_and_reaches_the_same_optimum(cold):
    problems, results = cold
    rng = np.random.default_rng(3)
    starts = [
        (
            r.trajectory.h * (1 + 0.01 * rng.standard_normal(r.trajectory.h.shape)),
            r.trajectory.v + 0.003 * rng.standard_normal(r.trajectory.v.shape),
        )
        for r in results
    ]
    warm = _quiet(solve_batch, problems, warm_start=starts)
    for w, c in zip(warm, results, strict=True):
        assert w.success
        assert abs(w.cost - c.cost) <= 1e-8 * c.cost
        assert w.n_inner < c.n_inner
        assert w.max_violation <= 1e-6
    # the initial point reported is the warm start, clipped and projected onto the goal
    h0 = np.clip(starts[0][0], 0.005, 0.7)
    np.testing.assert_array_equal(warm[0].initial.h, h0)
    np.testing.assert_allclose(warm[0].initial.X[-1], problems[0].goal, atol=1e-12)


def test_a_warm_start_in_a_mixed_batch_leaves_the_cold_rows_alone(cold):
    problems, results = cold
    mixed = _quiet(
        solve_batch,
        problems,
        warm_start=[None, (results[1].trajectory.h, results[1].trajectory.v), None],
    )
    for i in (0, 2):
        assert mixed[i].n_inner == results[i].n_inner
        np.testing.assert_allclose(mixed[i].trajectory.h, results[i].trajectory.h, atol=1e-9)


def test_kkt_multipliers_make_the_optimum_stationary():
    cfg = Config()
    problem = make_problem(cfg, *LONG)
    res = _quiet(solve, problem)
    assert res.success
    assert res.active["velocity"] > 0
    tr = Transcription.of(problem)
    data = BatchData.of([problem])
    h, v = res.trajectory.h, res.trajectory.v
    z = torch.as_tensor(np.concatenate([h, v.ravel()])[None], dtype=DTYPE)
    rho = kkt_multipliers(tr, z, data)
    assert bool((rho >= 0).all())
    vel = tr.layout().ineq["velocity"]
    assert float(rho[0, vel].max()) > 0  # the binding speed limit carries a multiplier

    # stationarity on the free variables, final-state multipliers eliminated: the full
    # constraint Jacobian row by row, not the estimator's near-active batched passes
    zz = z.clone().requires_grad_(True)
    N = tr.N

    def parts(zv):
        ev = evaluate(tr, zv[:, :N], zv[:, N:].reshape(1, N, 2), data)
        return ev.cost[0], ev.g[0]

    f, g = parts(zz)
    (gf,) = torch.autograd.grad(f, zz, retain_graph=True)
    G = torch.stack(
        [torch.autograd.grad(g[i], zz, retain_graph=True)[0][0] for i in range(g.shape[0])]
    )
    _, A = final_state_jacobian(z[:, :N], z[:, N:].reshape(1, N, 2), data.X0, data.Xd0, data.goal)
    lo = np.r_[np.full(N, cfg.limits.h_min), np.full(2 * N, -cfg.limits.a_max)]
    hi = np.r_[np.full(N, cfg.limits.h_max), np.full(2 * N, cfg.limits.a_max)]
    free = (z[0].numpy() > lo + 1e-10) & (z[0].numpy() < hi - 1e-10)
    Af = A[0].numpy()[:, free]
    Zb = np.linalg.svd(Af)[2][Af.shape[0] :].T

    def residual(r: np.ndarray) -> float:
        grad = gf[0].numpy() + G.numpy().T @ r
        return float(np.abs(Zb.T @ grad[free]).max())

    assert residual(rho[0].numpy()) <= 1e-4 * residual(np.zeros(g.shape[0]))


def test_bad_warm_starts_are_refused(cold):
    problems, results = cold
    h, v = results[0].trajectory.h, results[0].trajectory.v
    with pytest.raises(ConfigError, match=r"warm_start\[0\] has h of shape \(19,\)"):
        solve(problems[0], warm_start=(h[:-1], v))
    with pytest.raises(ConfigError, match=r"warm_start\[0\] holds NaN"):
        solve(problems[0], warm_start=(h, np.full_like(v, np.nan)))
    with pytest.raises(ConfigError, match="warm_start has 1 entries for 3 problems"):
        solve_batch(problems, warm_start=[(h, v)])


def test_scaled_trust_region_step_solves_the_ellipsoid_subproblem():
    """The step of the scaled model (the trust region ``|D d| <= r`` of warm rows) against
    SLSQP on the same subproblem: ``min gᵀd + ½ dᵀHd`` s.t. ``A d = 0``, ``|D d|² <= r²``,
    with an indefinite ``H`` (the step lies on the boundary)."""
    from scipy.optimize import minimize

    from pkmpipe.ald.trust_region import ReducedModel, scaled_model

    rng = np.random.default_rng(11)
    n, m, r = 7, 2, 0.3
    Q = rng.standard_normal((n, n))
    H = Q @ np.diag(np.linspace(-1.0, 4.0, n)) @ Q.T / n
    g = rng.standard_normal(n)
    A = rng.standard_normal((m, n))
    D = np.exp(rng.uniform(-1.0, 1.0, n))
    t = lambda a: torch.as_tensor(a[None], dtype=DTYPE)  # noqa: E731
    gS, HS, AS = scaled_model(t(g), t(H), t(A), t(D))
    d = (
        ReducedModel.of(gS, HS, AS, torch.ones((1, n), dtype=DTYPE)).step(
            torch.tensor([r], dtype=DTYPE)
        )
        / t(D)
    )[0].numpy()
    assert np.abs(A @ d).max() <= 1e-12
    assert np.linalg.norm(D * d) == pytest.approx(r, rel=1e-8)

    def q(x):
        return g @ x + 0.5 * x @ H @ x

    best = min(
        (
            minimize(
                q,
                x0,
                jac=lambda x: g + H @ x,
                method="SLSQP",
                tol=1e-14,
                constraints=[
                    {"type": "eq", "fun": lambda x: A @ x},
                    {"type": "ineq", "fun": lambda x: r * r - np.sum((D * x) ** 2)},
                ],
            )
            for x0 in rng.standard_normal((8, n)) * 0.05
        ),
        key=lambda res: res.fun if res.success else np.inf,
    )
    assert q(d) <= best.fun + 1e-9
    np.testing.assert_allclose(d, best.x, atol=1e-5)


def test_warm_rows_measure_relative_period_changes(cold):
    """The trust-region scale of a mixed batch: 1 on the cold row (its steps are the cold
    start's), ``WARM_PERIOD_SCALE / h_0`` on the periods of the warm row, 1 on its ``v``."""
    from pkmpipe.ald import WARM_PERIOD_SCALE, BatchSolver

    problems, results = cold
    h, v = results[0].trajectory.h, results[0].trajectory.v
    solver = BatchSolver(problems[:2], [(h, v), None])
    z = torch.as_tensor(np.concatenate([h, v.ravel()])[None].repeat(2, 0), dtype=DTYPE)
    solver.warm_rows = np.array([True, False])
    D = solver.warm_step_scale(z).numpy()
    N = problems[0].N
    np.testing.assert_array_equal(D[1], 1.0)
    np.testing.assert_array_equal(D[0, N:], 1.0)
    np.testing.assert_allclose(D[0, :N] * h, WARM_PERIOD_SCALE, rtol=1e-15)


def test_warm_starts_from_learned_plans_reach_the_cold_optimum(online_planner, online_config):
    """ALD from the learned plans of fresh moves: converged, within 1e-6 of the cold start's
    cost on most moves (a few land on another local optimum, SPEC §4), in fewer inner
    iterations (median) than the cold start."""
    from pkmpipe.dataset.pairs import draw_pairs

    pairs = draw_pairs(12, 515, online_config.workspace)
    problems = [make_problem(online_config, p[:2], p[2:]) for p in pairs]
    lb = online_planner.learned(pairs[:, :2], pairs[:, 2:])
    coldr = _quiet(solve_batch, problems)
    warm = _quiet(solve_batch, problems, warm_start=[(lb.h[i], lb.v[i]) for i in range(lb.n)])
    gap = np.array([(w.cost - c.cost) / c.cost for w, c in zip(warm, coldr, strict=True)])
    assert all(w.success for w in warm)
    assert all(w.max_violation <= 1e-6 for w in warm)
    assert np.median(np.abs(gap)) <= 1e-6
    assert np.mean(np.abs(gap) <= 1e-6) >= 0.6
    assert np.abs(gap).max() <= 1e-3  # distinct local optima differ by about 1e-3 at most
    assert np.median([w.n_inner for w in warm]) < np.median([c.n_inner for c in coldr])


def test_batched_results_score_each_row_as_alone(cold):
    """Every row's reported figures against an independent scoring of its own trajectory."""
    from pkmpipe.ocp.scoring import score

    problems, results = cold
    for p, r in zip(problems, results, strict=True):
        tr = Transcription.of(p)
        data = BatchData.of([p])
        h = torch.as_tensor(r.trajectory.h[None], dtype=DTYPE)
        v = torch.as_tensor(r.trajectory.v[None], dtype=DTYPE)
        ev = evaluate(tr, h, v, data)
        sc = score(tr, h, v, data, ev)
        assert r.cost == pytest.approx(float(ev.cost[0]), rel=1e-13)
        np.testing.assert_allclose(r.trajectory.X, ev.X[0].numpy(), atol=1e-14)
        np.testing.assert_allclose(r.trajectory.tau_start, ev.tau_start[0].numpy(), rtol=1e-12)
        for k, val in sc.violations_of(0).items():
            assert r.violations[k] == pytest.approx(val, abs=1e-14), k
        init = evaluate(
            tr,
            torch.as_tensor(r.initial.h[None], dtype=DTYPE),
            torch.as_tensor(r.initial.v[None], dtype=DTYPE),
            data,
        )
        np.testing.assert_allclose(r.initial.X, init.X[0].numpy(), atol=1e-14)
