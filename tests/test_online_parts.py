"""The pieces of the online planner: the move encoding, its basis, the exact repairs, and the
regressors' persistence (``pkmpipe.online.encoding``, ``.repair``, ``pkmpipe.fuzzy.baselines``).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator

from pkmpipe.config import Config
from pkmpipe.exceptions import DataError
from pkmpipe.fuzzy.baselines import KNNRegressor, MLPRegressor, RBFRegressor
from pkmpipe.machine import inverse_dynamics
from pkmpipe.online import repair
from pkmpipe.online.encoding import TrajectoryBasis, decode, encode, move_frame, n_features

N = 10


def _moves(rng, B=8, n=2):
    S = rng.uniform(-0.6, 0.6, (B, n))
    G = S + rng.uniform(0.1, 0.5, (B, n)) * rng.choice([-1, 1], (B, n))
    h = rng.uniform(0.05, 0.6, (B, N))
    v = rng.uniform(-0.3, 0.3, (B, N, n))
    v[:, -1] = -np.cumsum(h[:, :-1, None] * v[:, :-1], 1)[:, -1] / h[:, -1:]  # rest at the end
    return S, G, h, v


@pytest.mark.parametrize("n", [2, 3, 6])
def test_move_frame_is_orthonormal_and_points_along_the_move(rng, n):
    S, G, _, _ = _moves(rng, n=n)
    L, E = move_frame(S, G)
    np.testing.assert_allclose(L, np.linalg.norm(G - S, axis=1))
    np.testing.assert_allclose(E[:, :, 0], (G - S) / L[:, None], atol=1e-15)
    np.testing.assert_allclose(
        np.einsum("bij,bik->bjk", E, E), np.broadcast_to(np.eye(n), E.shape), atol=1e-14
    )


def test_coincident_start_and_goal_are_refused():
    S = np.array([[0.1, -1.0]])
    with pytest.raises(DataError, match="start and goal coincide"):
        move_frame(S, S)


@pytest.mark.parametrize("n", [2, 3])
def test_decode_inverts_encode(rng, n):
    S, G, h, v = _moves(rng, n=n)
    F = encode(h, v, S, G, 0.7, 0.2)
    assert F.shape == (len(S), n_features(N, n))
    h2, Xd = decode(F, S, G, N, 0.7, 0.2)
    np.testing.assert_allclose(h2, h, atol=1e-15)
    np.testing.assert_allclose(repair.accelerations(h2, Xd), v, atol=1e-12)
    assert np.all(Xd[:, 0] == 0)
    assert np.all(Xd[:, -1] == 0)


def test_basis_round_trip_and_explained_variance(rng):
    S, G, h, v = _moves(rng, B=30)
    F = encode(h, v, S, G, 0.7, 0.2)
    full = TrajectoryBasis.fit(F, 100)
    np.testing.assert_allclose(full.features(full.coefficients(F)), F, atol=1e-12)
    assert full.explained[-1] == pytest.approx(1.0)
    assert np.all(np.diff(full.explained) >= -1e-15)
    small = TrajectoryBasis.fit(F, 3)
    assert small.n_components == 3
    # the truncated reconstruction is the orthogonal projection: its error is orthogonal
    R = (small.features(small.coefficients(F)) - F) / small.scale
    np.testing.assert_allclose(R @ small.components.T, 0.0, atol=1e-10)


def test_fit_distance_covers_the_move_inside_the_bounds(rng):
    S, G, h, v = _moves(rng)
    L, E = move_frame(S, G)
    Xd = np.concatenate([np.zeros((len(S), 1, 2)), np.cumsum(h[..., None] * v, 1)], 1)
    Xd = np.abs(Xd) * np.sign(G - S)[:, None]  # moving towards the goal on every axis
    Xd[:, -1] = 0
    hf = repair.fit_distance(h * 3.0, Xd, L, E[:, :, 0], 0.005, 0.7)
    assert hf.min() >= 0.005
    assert hf.max() <= 0.7
    sp = np.einsum("bki,bi->bk", Xd, E[:, :, 0])
    covered = (hf * 0.5 * (sp[:, 1:] + sp[:, :-1])).sum(1)
    reachable = (0.7 * 0.5 * (sp[:, 1:] + sp[:, :-1])).sum(1) >= L
    np.testing.assert_allclose(covered[reachable], L[reachable], rtol=1e-12)


def test_clamp_speed():
    Xd = np.array([[[0.0, 0.0], [0.3, -0.25], [0.1, 0.0]]])
    out = repair.clamp_speed(Xd, 0.2, 0.01)
    np.testing.assert_allclose(out, [[[0, 0], [0.198, -0.198], [0.1, 0.0]]])


def test_stretched_periods_bring_the_forces_inside_the_margin(rng):
    cfg = Config()
    lim, m = cfg.limits, cfg.machine
    B = 6
    X = np.tile(np.array([[0.0, -1.2]]), (B, N, 1)) + rng.uniform(-0.3, 0.3, (B, N, 2))
    Xd = rng.uniform(-0.15, 0.15, (B, N, 2))
    v = rng.uniform(-1.0, 1.0, (B, N, 2))  # far beyond the force limits for most
    h = rng.uniform(0.05, 0.3, (B, N))
    tau = inverse_dynamics(X, Xd, v, m)
    rest = inverse_dynamics(X, Xd, 0 * v, m)
    hs = repair.stretch_periods(
        h, (tau,), (rest,), np.array(lim.tau_min), np.array(lim.tau_max), 0.01, 10.0
    )
    assert np.all(hs >= h)
    # at fixed velocities the acceleration over a stretched period is v h / hs
    after = inverse_dynamics(X, Xd, v * (h / hs)[..., None], m)
    assert np.all(after <= 0.99 * np.array(lim.tau_max) + 1e-9)
    assert np.all(after >= 0.99 * np.array(lim.tau_min) - 1e-9)
    inside = (np.abs(tau) <= 0.99 * np.array(lim.tau_max)).all(-1)
    np.testing.assert_array_equal(hs[inside], h[inside])  # nothing to repair, nothing changed


# --- regressors -------------------------------------------------------------------------------


def test_rbf_regressor_is_scipys_thin_plate_spline_and_its_loo_is_exact(rng):
    X = rng.uniform(size=(40, 3))
    Y = np.stack([np.sin(3 * X[:, 0]) + X[:, 1] ** 2, X[:, 2] * X[:, 0]], 1)
    m = RBFRegressor(sweeps=1).fit(X, Y)
    Z = (X - X.min(0)) / (X.max(0) - X.min(0)) * m.scales_
    ref = RBFInterpolator(Z, Y, kernel="thin_plate_spline", smoothing=m.smoothing_, degree=1)
    Xq = rng.uniform(size=(7, 3))
    Zq = (Xq - X.min(0)) / (X.max(0) - X.min(0)) * m.scales_
    np.testing.assert_allclose(m.predict(Xq), ref(Zq), atol=1e-10)
    # leave-one-out RMS against refitting without each point
    errs = []
    for i in range(len(X)):
        keep = np.arange(len(X)) != i
        r = RBFInterpolator(
            Z[keep], Y[keep], kernel="thin_plate_spline", smoothing=m.smoothing_, degree=1
        )
        errs.append(r(Z[i : i + 1])[0] - Y[i])
    assert m.loo_rms_ == pytest.approx(float(np.sqrt(np.mean(np.square(errs)))), rel=1e-6)


def test_rbf_scales_find_the_input_that_does_not_matter(rng):
    X = rng.uniform(size=(80, 3))
    Y = np.sin(3 * X[:, :1]) + X[:, 2:] ** 2  # the middle input is irrelevant
    m = RBFRegressor().fit(X, Y)
    assert m.scales_[1] <= 0.1 * m.scales_.max()


@pytest.mark.parametrize(
    "make",
    [
        lambda: RBFRegressor(sweeps=1),
        lambda: KNNRegressor(4, "distance"),
        lambda: MLPRegressor(hidden=(8,), epochs=50),
    ],
)
def test_state_round_trip_predicts_the_same(rng, make):
    X = rng.uniform(size=(30, 3))
    Y = np.stack([X.sum(1), X[:, 0] * X[:, 1]], 1)
    m = make().fit(X, Y)
    again = type(m).from_state({k: np.asarray(v) for k, v in m.state().items()})
    Xq = rng.uniform(size=(5, 3))
    np.testing.assert_array_equal(again.predict(Xq), m.predict(Xq))
