"""Batched transcription (SPEC §3-5): rollout, forces, cost (eq. 17), constraints, and the AL
pieces the solver builds on it (gradient, final-state Jacobian, projection)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.integrate import quad

from pkmpipe.ald import ALParams, BatchSolver
from pkmpipe.config import Config
from pkmpipe.machine import condition_number, inverse_dynamics
from pkmpipe.ocp.integrators import step_exact
from pkmpipe.ocp.problem import PAPER_PASSAGES, make_problem
from pkmpipe.ocp.transcription import (
    DTYPE,
    INEQUALITY_KINDS,
    BatchData,
    Transcription,
    evaluate,
    final_state,
    forces,
    rollout,
)

N = 20
STARTS = [(-0.7, -1.1), (0.3, -0.9), (-0.2, -1.5)]
GOALS = [(0.7, -1.6), (-0.4, -1.3), (0.5, -1.0)]


def _t(a) -> torch.Tensor:
    return torch.as_tensor(np.asarray(a, dtype=float), dtype=DTYPE)


def _problems(cfg: Config, **kw):
    return [make_problem(cfg, s, g, **kw) for s, g in zip(STARTS, GOALS, strict=True)]


def _data(cfg: Config, Xd0=None, **kw) -> tuple[Transcription, BatchData]:
    probs = _problems(cfg, **kw)
    data = BatchData.of(probs)
    if Xd0 is not None:
        data = dataclasses.replace(data, Xd0=_t(Xd0))
    return Transcription.of(probs[0]), data


def _random_hv(rng: np.random.Generator, B: int = 3) -> tuple[np.ndarray, np.ndarray]:
    h = rng.uniform(0.2, 0.6, (B, N))
    v = rng.uniform(-0.08, 0.08, (B, N, 2))
    return h, v


def _wavy_hv(rng: np.random.Generator, B: int = 3, amp: float = 0.15):
    """Periods and accelerations of a bounded excursion (zero-mean waves plus noise) that pushes
    speed and force constraints past their limits while staying inside the legs' reach."""
    h = rng.uniform(0.3, 0.5, (B, N))
    t = np.concatenate([np.zeros((B, 1)), np.cumsum(h, 1)[:, :-1]], 1)[..., None]
    w = 2 * np.pi / h.sum(1)[:, None, None]
    sign = rng.choice([-1.0, 1.0], (B, 1, 2))
    # v = a cos(w t): speed a/w sin(w t), excursion a/w² (1 - cos(w t)) <= 0.5 m
    v = sign * amp * np.cos(w * t) + rng.uniform(-0.02, 0.02, (B, N, 2))
    return h, v


XD0 = np.array([[0.02, -0.01], [0.0, 0.05], [-0.03, 0.0]])


# --- rollout ----------------------------------------------------------------------------------


def test_rollout_is_the_exact_step_loop(rng):
    cfg = Config()
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    X, Xd = rollout(tr, _t(h), _t(v), data)
    assert X.shape == Xd.shape == (3, N + 1, 2)
    Xl, Xdl = [np.array(STARTS)], [XD0]
    for k in range(N):
        a, b = step_exact(Xl[-1], Xdl[-1], v[:, k], h[:, k])
        Xl.append(a)
        Xdl.append(b)
    np.testing.assert_allclose(X.numpy(), np.stack(Xl, 1), rtol=0, atol=1e-13)
    np.testing.assert_allclose(Xd.numpy(), np.stack(Xdl, 1), rtol=0, atol=1e-14)


@pytest.mark.parametrize("integrator", ["rk4", "abm4"])
def test_rollout_with_linear_contact_is_the_exponential(rng, integrator):
    """``ẍ = v - λ ẋ`` per axis, solved in closed form interval after interval."""
    C_v, C_dec = (600.0, 900.0), (2e-3, 1e-3)
    lam = np.array([C_v[0] * C_dec[0], C_v[1] * C_dec[1]])
    cfg = Config().replace(
        machine=dataclasses.replace(Config().machine, C_v=C_v, C_dec=C_dec),
        problem=dataclasses.replace(Config().problem, integrator=integrator, substeps=16),
    )
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    X, Xd = rollout(tr, _t(h), _t(v), data)
    x, xd = np.array(STARTS), XD0.copy()
    for k in range(N):
        t = h[:, k, None]
        vinf = v[:, k] / lam
        e = np.exp(-lam * t)
        x, xd = x + vinf * t + (xd - vinf) * (1 - e) / lam, vinf + (xd - vinf) * e
        np.testing.assert_allclose(X[:, k + 1].numpy(), x, rtol=0, atol=1e-8)
        np.testing.assert_allclose(Xd[:, k + 1].numpy(), xd, rtol=0, atol=1e-8)


# --- forces ----------------------------------------------------------------------------------


def test_forces_are_inverse_dynamics_at_both_ends(rng):
    cfg = Config()
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    X, Xd = rollout(tr, _t(h), _t(v), data)
    tm, tp = forces(tr, X[:, :-1], Xd[:, :-1], X[:, 1:], Xd[:, 1:], _t(v))
    Xn, Xdn = X.numpy(), Xd.numpy()
    for k in range(N):
        want_m = inverse_dynamics(Xn[:, k], Xdn[:, k], v[:, k], cfg.machine)
        want_p = inverse_dynamics(Xn[:, k + 1], Xdn[:, k + 1], v[:, k], cfg.machine)
        np.testing.assert_allclose(tm[:, k].numpy(), want_m, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(tp[:, k].numpy(), want_p, rtol=1e-12, atol=1e-9)
    # the forces are not trivially equal at both ends
    assert np.abs(tm.numpy() - tp.numpy()).max() > 1.0


def test_forces_with_contact_feedback_use_the_decoupled_acceleration(rng):
    m = dataclasses.replace(
        Config().machine, C_v=(400.0, 300.0), C_d=(20.0, 10.0), C_dec=(1e-3, 2e-3)
    )
    cfg = Config().replace(
        machine=m, problem=dataclasses.replace(Config().problem, integrator="rk4")
    )
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    X, Xd = rollout(tr, _t(h), _t(v), data)
    tm, tp = forces(tr, X[:, :-1], Xd[:, :-1], X[:, 1:], Xd[:, 1:], _t(v))
    Xn, Xdn = X.numpy(), Xd.numpy()

    def acc(xd, vk):
        fc = np.array(m.C_v) * xd + np.array(m.C_d) * (2 / math.pi) * np.arctan(xd / m.eps_f)
        return vk - np.array(m.C_dec) * fc

    for k in (0, 7, N - 1):
        want_m = inverse_dynamics(Xn[:, k], Xdn[:, k], acc(Xdn[:, k], v[:, k]), m)
        want_p = inverse_dynamics(Xn[:, k + 1], Xdn[:, k + 1], acc(Xdn[:, k + 1], v[:, k]), m)
        np.testing.assert_allclose(tm[:, k].numpy(), want_m, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(tp[:, k].numpy(), want_p, rtol=1e-12, atol=1e-9)


# --- cost --------------------------------------------------------------------------------------

WEIGHTS = ["cost.w_e=2.0", "cost.w_v=0.5", "cost.w_t=3.0"]


def test_kinetic_term_is_the_integral_of_the_speed(rng):
    cfg = Config().with_overrides(WEIGHTS)
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    ev = evaluate(tr, _t(h), _t(v), data)
    Xd = ev.Xd.numpy()
    for b in range(3):
        total = 0.0
        for k in range(N):
            val, _ = quad(
                lambda t, b=b, k=k: float(np.sum((Xd[b, k] + t * v[b, k]) ** 2)),
                0.0,
                h[b, k],
                epsabs=1e-15,
                epsrel=1e-13,
            )
            total += val
        want = 0.5 * total / cfg.limits.v_max**2
        assert float(ev.cost_kinetic[b]) == pytest.approx(want, rel=1e-12)


def _e(tau: np.ndarray, cfg: Config) -> np.ndarray:
    return ((tau / np.array(cfg.limits.tau_max)) ** 2).sum(-1)


def test_energy_and_time_terms_by_definition(rng):
    cfg = Config().with_overrides(WEIGHTS)
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    ev = evaluate(tr, _t(h), _t(v), data)
    Xn, Xdn = ev.X.numpy(), ev.Xd.numpy()
    tm = inverse_dynamics(Xn[:, :-1], Xdn[:, :-1], v, cfg.machine)
    tp = inverse_dynamics(Xn[:, 1:], Xdn[:, 1:], v, cfg.machine)
    want = 2.0 * (0.5 * h * (_e(tm, cfg) + _e(tp, cfg))).sum(-1)
    np.testing.assert_allclose(ev.cost_energy.numpy(), want, rtol=1e-12)
    np.testing.assert_allclose(ev.cost_time.numpy(), 3.0 * h.sum(-1), rtol=1e-14)
    np.testing.assert_allclose(
        ev.cost.numpy(), (ev.cost_energy + ev.cost_kinetic + ev.cost_time).numpy(), rtol=1e-15
    )


def test_left_point_quadrature(rng):
    cfg = Config().with_overrides([*WEIGHTS, 'cost.quadrature="left"'])
    tr, data = _data(cfg, Xd0=XD0)
    h, v = _random_hv(rng)
    ev = evaluate(tr, _t(h), _t(v), data)
    Xn, Xdn = ev.X.numpy(), ev.Xd.numpy()
    tm = inverse_dynamics(Xn[:, :-1], Xdn[:, :-1], v, cfg.machine)
    # paper: Σ h_k [w_e e(tau_k) + w_v |Ẋ_k|² / v_max² + w_t]
    np.testing.assert_allclose(ev.cost_energy.numpy(), 2.0 * (h * _e(tm, cfg)).sum(-1), rtol=1e-12)
    kin = 0.5 * (h * (Xdn[:, :-1] ** 2).sum(-1)).sum(-1) / cfg.limits.v_max**2
    np.testing.assert_allclose(ev.cost_kinetic.numpy(), kin, rtol=1e-12)
    np.testing.assert_allclose(ev.cost_time.numpy(), 3.0 * h.sum(-1), rtol=1e-14)


def test_energy_only_drops_the_time_term(rng):
    cfg = Config().with_overrides(WEIGHTS)
    tr, data = _data(cfg, energy_only=True)
    assert tr.weights == (2.0, 0.5, 0.0)
    assert tr.bounds()[0] == (0.5, 0.5)
    h = np.full((3, N), 0.5)
    _, v = _random_hv(rng)
    ev = evaluate(tr, _t(h), _t(v), data)
    assert np.all(ev.cost_time.numpy() == 0.0)


# --- constraints --------------------------------------------------------------------------------


A_GENTLE = 0.004  # m/s²: peak speed 0.018 m/s, 0.081 m per axis over 9 s


def _rest_to_rest(B: int, T: float, a: float = A_GENTLE) -> tuple[np.ndarray, np.ndarray]:
    """Accelerate for half the periods, brake for the other half (gentle, feasible)."""
    h = np.full((B, N), T / N)
    v = np.zeros((B, N, 2))
    v[:, : N // 2] = a
    v[:, N // 2 :] = -a
    return h, v


def _g(cfg: Config, h, v, X0=None, **kw):
    tr, data = _data(cfg, **kw)
    if X0 is not None:
        data = dataclasses.replace(data, X0=_t(X0))
    ev = evaluate(tr, _t(h), _t(v), data)
    return tr.layout(), ev


def test_a_gentle_move_is_feasible():
    lay, ev = _g(Config(), *_rest_to_rest(3, 9.0))
    assert float(ev.g.max()) <= 0.0
    assert lay.n_ineq == ev.g.shape[1]
    assert list(lay.ineq) == list(INEQUALITY_KINDS)


def _kind_max(lay, ev, kind):
    return ev.g[:, lay.ineq[kind]].amax(-1).numpy()


def test_velocity_violation_is_positive_and_scaled():
    cfg = Config()
    h, v = _rest_to_rest(3, 9.0)
    # peak speed a * T/2 = 0.22 m/s per axis = 1.1 v_max
    v = v * (0.22 / (A_GENTLE * 4.5))
    lay, ev = _g(cfg, h, v)
    assert _kind_max(lay, ev, "velocity") == pytest.approx([0.1] * 3, rel=1e-9)
    # backwards: the lower bound fires the same way
    lay, ev = _g(cfg, h, -v)
    assert _kind_max(lay, ev, "velocity") == pytest.approx([0.1] * 3, rel=1e-9)


def test_workspace_violation_is_positive_and_scaled():
    cfg = Config()
    h, v = _rest_to_rest(3, 9.0, a=0.0)  # stand still
    # at rest 0.08 m right of x_max (half-width 0.8): scaled violation 0.1
    lay, ev = _g(cfg, h, v, X0=[[0.88, -1.0]] * 3)
    assert _kind_max(lay, ev, "workspace") == pytest.approx([0.1] * 3, rel=1e-9)
    # 0.05 m below y_min (half-height 0.5)
    lay, ev = _g(cfg, h, v, X0=[[0.0, -1.77]] * 3)
    assert _kind_max(lay, ev, "workspace") == pytest.approx([0.1] * 3, rel=1e-9)
    # inside: every workspace constraint negative
    lay, ev = _g(cfg, h, v, X0=[[0.79, -0.73]] * 3)
    assert (_kind_max(lay, ev, "workspace") < 0).all()


@pytest.mark.parametrize(
    "overrides",
    [[], ["limits.tau_min=[-400.0, -300.0]", "limits.tau_max=[650.0, 500.0]"]],
    ids=["symmetric", "asymmetric"],
)
def test_force_violation_is_positive_and_scaled(overrides):
    cfg = Config().with_overrides(overrides)
    h, v = _rest_to_rest(3, 9.0, a=0.0)
    v[:, 0] = [2.0, 0.0]  # a hard push at the start, from rest
    v[:, 1] = [-2.0, 0.0]  # and back to rest
    lay, ev = _g(cfg, h, v)
    X, Xd = ev.X.numpy(), ev.Xd.numpy()
    tau = np.concatenate(
        [
            inverse_dynamics(X[:, :-1], Xd[:, :-1], v, cfg.machine),
            inverse_dynamics(X[:, 1:], Xd[:, 1:], v, cfg.machine),
        ],
        1,
    )
    tmax, tmin = np.array(cfg.limits.tau_max), np.array(cfg.limits.tau_min)
    want = np.maximum((tau - tmax) / tmax, (tmin - tau) / -tmin).max((1, 2))
    assert (want > 0).all()
    np.testing.assert_allclose(_kind_max(lay, ev, "force"), want, rtol=1e-12)
    # every force constraint, each bound scaled by its own limit (compared as sorted sets:
    # the stacking order is the transcription's business)
    every = np.concatenate(
        [((tau - tmax) / tmax).reshape(3, -1), ((tmin - tau) / -tmin).reshape(3, -1)], 1
    )
    got = ev.g[:, lay.ineq["force"]].numpy()
    np.testing.assert_allclose(np.sort(got, 1), np.sort(every, 1), rtol=1e-12, atol=1e-14)
    # the gentle move keeps every force inside
    lay, ev = _g(cfg, *_rest_to_rest(3, 9.0))
    assert (_kind_max(lay, ev, "force") < 0).all()


def test_travel_time_violation():
    lay, ev = _g(Config(), *_rest_to_rest(3, 11.0))
    # (11 - 10) / 10
    assert _kind_max(lay, ev, "travel_time") == pytest.approx([0.1] * 3, rel=1e-12)
    lay, ev = _g(Config(), *_rest_to_rest(3, 9.0))
    assert _kind_max(lay, ev, "travel_time") == pytest.approx([-0.1] * 3, rel=1e-12)


def test_conditioning_violation():
    cfg = Config().with_overrides(["limits.kappa_max=4.1"])
    h, v = _rest_to_rest(3, 9.0, a=0.0)
    x0 = np.array([[-0.7, -1.0], [0.0, -1.0], [0.7, -1.0]])
    # the moves start where kappa > 4.1 (make_problem refuses those): the default's moves,
    # transcribed with the tight limit
    _, data = _data(Config())
    tr = Transcription(cfg, (), False)
    ev = evaluate(tr, _t(h), _t(v), dataclasses.replace(data, X0=_t(x0)))
    lay = tr.layout()
    kappa = condition_number(x0[:, 0], cfg.machine)
    got = _kind_max(lay, ev, "conditioning")
    np.testing.assert_allclose(got, np.maximum((kappa - 4.1) / 4.1, (1.0 - kappa) / 1.0))
    assert ((got > 0) == (kappa > 4.1)).all()
    assert (got > 0).any()
    assert (got < 0).any()


def test_passage_inequality_sign():
    cfg = Config()
    h, v = _rest_to_rest(3, 9.0, a=0.0)  # at rest at the start
    idx = (7, 12, 14)
    tr, data = _data(cfg, passages=PAPER_PASSAGES, passage_indices=idx)
    lay = tr.layout()
    tol = cfg.limits.tol_pass
    for dist, sign in ((0.5 * tol, -1), (2.0 * tol, 1)):
        pts = torch.tensor(STARTS, dtype=DTYPE)[:, None].repeat(1, 3, 1)
        pts[:, :, 0] += dist
        ev = evaluate(tr, _t(h), _t(v), dataclasses.replace(data, passages=pts))
        g = ev.g[:, lay.ineq["passage"]].numpy()
        # (d² - tol²) / (2 tol)
        np.testing.assert_allclose(g, (dist**2 - tol**2) / (2 * tol), rtol=1e-9)
        assert (np.sign(g) == sign).all()


def test_exact_passages_are_equalities():
    cfg = Config().with_overrides(["limits.tol_pass=0.0"])
    tr, data = _data(cfg, passages=PAPER_PASSAGES, passage_indices=(7, 12, 14))
    assert tr.exact_passages
    lay = tr.layout()
    assert lay.n_eq == 6
    assert lay.ineq["passage"].stop == lay.ineq["passage"].start
    rng = np.random.default_rng(3)
    h, v = _random_hv(rng)
    ev = evaluate(tr, _t(h), _t(v), data)
    want = (ev.X.numpy()[:, [7, 12, 14]] - np.array(PAPER_PASSAGES)).reshape(3, -1)
    np.testing.assert_allclose(ev.s.numpy(), want, rtol=0, atol=1e-15)


def test_final_residual():
    cfg = Config()
    tr, data = _data(cfg)
    rng = np.random.default_rng(4)
    h, v = _random_hv(rng)
    ev = evaluate(tr, _t(h), _t(v), data)
    want = np.concatenate([ev.X.numpy()[:, -1] - np.array(GOALS), ev.Xd.numpy()[:, -1]], 1)
    np.testing.assert_allclose(ev.final.numpy(), want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(final_state(tr, _t(h), _t(v), data).numpy(), want, atol=1e-15)


# --- the solver's pieces: AL gradient, final-state Jacobian, projection ----------------------


def _solver(cfg: Config, **kw) -> BatchSolver:
    return BatchSolver(_problems(cfg, **kw))


def _z(h: np.ndarray, v: np.ndarray) -> torch.Tensor:
    return _t(np.concatenate([h, v.reshape(len(h), -1)], 1))


@pytest.mark.parametrize(
    ("overrides", "kw"),
    [
        ([], {}),
        ([], {"passages": PAPER_PASSAGES}),
        (["limits.tol_pass=0.0"], {"passages": PAPER_PASSAGES}),
        ([*WEIGHTS, 'cost.quadrature="left"'], {}),
    ],
    ids=["plain", "passages", "exact-passages", "left"],
)
def test_al_gradient_matches_central_differences(overrides, kw):
    cfg = Config().with_overrides(overrides)
    solver = _solver(cfg, **kw)
    rng = np.random.default_rng(11)
    h, v = _wavy_hv(rng)  # some force and velocity constraints near or past their limits
    z = _z(h, v)
    lay = solver.layout
    rho = _t(rng.uniform(0.0, 3.0, (3, lay.n_ineq)) * (rng.random((3, lay.n_ineq)) < 0.5))
    sigma = _t(rng.normal(size=(3, lay.n_eq)))
    prm = ALParams(solver.data, rho, sigma, _t([10.0, 30.0, 100.0]))
    f, g = solver.value_and_grad(z, prm)
    n = z.shape[1]
    eps = 1e-6
    for b in range(3):
        E = torch.eye(n, dtype=DTYPE) * eps
        Z = torch.cat([z[b] + E, z[b] - E])
        pb = prm.index(torch.full((2 * n,), b))
        with torch.no_grad():
            F = solver.al_value(Z, pb)
        fd = (F[:n] - F[n:]) / (2 * eps)
        scale = float(g[b].abs().max())
        np.testing.assert_allclose(g[b].numpy(), fd.numpy(), rtol=0, atol=1e-6 * scale)
        assert float(f[b]) == pytest.approx(
            float(solver.al_value(z[b : b + 1], prm.index(torch.tensor([b])))[0]), rel=1e-14
        )
    # the penalty terms do contribute (else the test would only check the cost)
    plain = solver.evaluate(z, solver.data).cost
    assert (f - plain).abs().min() > 1e-3


@pytest.mark.parametrize(
    ("overrides", "kw"),
    [
        ([], {}),
        ([], {"passages": PAPER_PASSAGES}),
        (["limits.tol_pass=0.0"], {"passages": PAPER_PASSAGES}),
    ],
    ids=["plain", "passages", "exact-passages"],
)
def test_exact_hessian_matches_dense_autodiff(overrides, kw):
    """The period-by-period Hessian (closed-form chain rule through the rollout) against
    torch's dense Hessian of the whole AL."""
    cfg = Config().with_overrides(overrides)
    solver = _solver(cfg, **kw)
    assert solver.structured
    rng = np.random.default_rng(12)
    h, v = _wavy_hv(rng)
    h[0, :] = 0.52  # travel time 10.4 s > T_max: its penalty term is on for this row
    z = _z(h, v)
    lay = solver.layout
    rho = _t(rng.uniform(0.0, 3.0, (3, lay.n_ineq)) * (rng.random((3, lay.n_ineq)) < 0.5))
    sigma = _t(rng.normal(size=(3, lay.n_eq)))
    prm = ALParams(solver.data, rho, sigma, _t([10.0, 30.0, 100.0]))
    f, g, H = solver.exact_derivatives(z, prm)
    f0, g0 = solver.value_and_grad(z, prm)
    assert torch.isfinite(g0).all()
    np.testing.assert_allclose(f.numpy(), f0.numpy(), rtol=1e-13)
    np.testing.assert_allclose(
        g.numpy(), g0.numpy(), rtol=1e-10, atol=1e-10 * float(g0.abs().max())
    )
    for b in range(3):
        pb = prm.index(torch.tensor([b]))
        Hd = torch.autograd.functional.hessian(
            lambda zz, pb=pb: solver.al_value(zz[None], pb)[0], z[b]
        )
        scale = float(Hd.abs().max())
        np.testing.assert_allclose(H[b].numpy(), Hd.numpy(), rtol=0, atol=1e-9 * scale)


def test_final_curvature_matches_autodiff_of_the_final_state():
    """Σ λ_i ∇²c_i of the final state (closed form) against torch's Hessian of λᵀ c."""
    solver = _solver(Config())
    rng = np.random.default_rng(5)
    h, v = _wavy_hv(rng)
    z = _z(h, v)
    lam = _t(rng.normal(size=(3, 4)))
    C = solver.final_curvature(z, lam)
    for b in range(3):
        data = solver.data.index(torch.tensor([b]))
        Hd = torch.autograd.functional.hessian(
            lambda zz, b=b, data=data: (
                final_state(solver.tr, *solver.split(zz[None]), data)[0] * lam[b]
            ).sum(),
            z[b],
        )
        assert float(Hd.abs().max()) > 1.0  # the curvature is not trivially zero
        np.testing.assert_allclose(
            C[b].numpy(), Hd.numpy(), rtol=0, atol=1e-12 * float(Hd.abs().max())
        )


def test_final_jacobian_closed_form_matches_autodiff(rng):
    solver = _solver(Config())
    assert solver.linear_final
    h, v = _random_hv(rng)
    z = _z(h, v)
    c1, A1 = solver.final_jacobian(z, solver.data)
    solver.linear_final = False
    c2, A2 = solver.final_jacobian(z, solver.data)
    assert A1.shape == (3, 4, 3 * N)
    np.testing.assert_allclose(c1.numpy(), c2.numpy(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(A1.numpy(), A2.numpy(), rtol=1e-12, atol=1e-13)
    # and both are the residual of the rollout
    np.testing.assert_allclose(
        c1.numpy(), final_state(solver.tr, _t(h), _t(v), solver.data).numpy(), atol=1e-14
    )


def _final_map_v(h_row: np.ndarray) -> np.ndarray:
    """Matrix ``(4, 2N)`` of the final state in ``v`` for fixed periods, from unit inputs,
    with an independent numpy rollout (the map is affine in ``v``)."""
    cols = []
    for j in range(2 * N):
        v = np.zeros(2 * N)
        v[j] = 1.0
        v = v.reshape(N, 2)
        X, Xd = np.zeros(2), np.zeros(2)
        for k in range(N):
            X, Xd = X + h_row[k] * Xd + 0.5 * h_row[k] ** 2 * v[k], Xd + h_row[k] * v[k]
        cols.append(np.concatenate([X, Xd]))
    return np.array(cols).T


@pytest.mark.parametrize("with_fixed", [False, True])
def test_restore_is_exact_and_minimum_norm(rng, with_fixed):
    solver = _solver(Config())
    h, v = _random_hv(rng)
    z = _z(h, v)
    free = torch.ones_like(z)
    if with_fixed:
        free[:, N + 4 : N + 10] = 0.0  # v_2, v_3, v_4 held (at a bound, say)
    zr = solver.restore(z, solver.data, free)
    # h and the held components untouched
    np.testing.assert_array_equal(zr[:, :N].numpy(), h)
    held = (free == 0).numpy()
    np.testing.assert_array_equal(zr.numpy()[held], z.numpy()[held])
    # the final state is met
    fin = final_state(solver.tr, zr[:, :N], zr[:, N:].reshape(3, N, 2), solver.data).numpy()
    assert np.abs(fin).max() < 1e-13
    # and the change of v is the minimum-norm one (numpy lstsq on the free columns)
    c0 = final_state(solver.tr, _t(h), _t(v), solver.data).numpy()
    for b in range(3):
        A = _final_map_v(h[b])
        cols = free[b, N:].numpy() > 0
        dv = np.zeros(2 * N)
        dv[cols] = np.linalg.lstsq(A[:, cols], -c0[b], rcond=None)[0]
        np.testing.assert_allclose((zr - z)[b, N:].numpy(), dv, rtol=1e-9, atol=1e-12)
