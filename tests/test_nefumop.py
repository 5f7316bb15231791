"""NeFuMOP (SPEC §7): layers, LSE consequents, LM premises, hybrid training; baselines.

Cross-checks: the six layers against a direct per-rule loop written here; the least squares
against consequents known by construction; the analytic Jacobian against central finite
differences; the LM premises against ``scipy.optimize.least_squares(method="lm")`` on the
same residual (computed here independently); the variable-projection gradient against finite
differences of the reduced objective, and its LM against scipy's on the reduced residual.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from pkmpipe.config import TrainConfig
from pkmpipe.exceptions import ConfigError, DataError, NotFittedError
from pkmpipe.fuzzy.baselines import KNNRegressor, MLPRegressor, RidgeRegressor
from pkmpipe.fuzzy.nefumop import (
    DEFAULT_EPS,
    NeFuMOP,
    Normalizer,
    fit_nefumop,
    layer_outputs,
    lm_premises,
    lm_varpro,
    premise_jacobian,
    premises_from_clusters,
    solve_consequents,
    varpro_jacobian,
)
from pkmpipe.fuzzy.subclust import SubtractiveClustering


def direct_outputs(
    X: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    C: np.ndarray,
    kind: str,
    eps: float = DEFAULT_EPS,
) -> np.ndarray:
    """The six layers for one sample and one rule at a time, in plain Python floats."""
    k, d = a.shape
    m = C.shape[1]
    out = np.zeros((len(X), m))
    for n, x in enumerate(X):
        w = []
        for j in range(k):
            prod = 1.0
            for i in range(d):
                prod *= math.exp(-(((x[i] - a[j, i]) / b[j, i]) ** 2))
            w.append(prod)
        total = sum(w)
        for q in range(m):
            acc = 0.0
            for j in range(k):
                if kind == "tsukamoto":
                    wc = min(max(w[j], eps), 1.0 - eps)
                    z = C[j, q] + C[k + j, q] * math.log(wc / (1.0 - wc))
                else:
                    row = C[j * (d + 1) : (j + 1) * (d + 1), q]
                    z = row[0] + sum(row[1 + i] * x[i] for i in range(d))
                acc += w[j] / total * z
            out[n, q] = acc
    return out


def random_model(
    rng: np.random.Generator, k: int, d: int, m: int, kind: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    a = rng.uniform(0.1, 0.9, size=(k, d))
    b = rng.uniform(0.3, 0.6, size=(k, d))
    rows = 2 * k if kind == "tsukamoto" else k * (d + 1)
    C = rng.normal(size=(rows, m))
    if kind == "tsukamoto":
        C[k:] *= 0.1  # slopes s: modest, as trained models have
    return a, b, C


@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
def test_layers_match_direct_per_rule_loop(kind: str) -> None:
    rng = np.random.default_rng(0)
    a, b, C = random_model(rng, 4, 3, 2, kind)
    X = rng.uniform(0, 1, size=(25, 3))
    X[0] = a[2]  # w = 1 exactly: clipped to 1 - eps before the inversion
    X[1] = [2.5, -1.5, 2.5]  # every w tiny (~1e-20): clipped to eps
    L = layer_outputs(X, a, b, C, kind)
    np.testing.assert_allclose(L["o"], direct_outputs(X, a, b, C, kind), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(L["w"], np.prod(L["mu"], axis=2), rtol=1e-12)
    np.testing.assert_allclose(L["wbar"].sum(axis=1), 1.0, rtol=1e-14)
    if kind == "tsukamoto":
        g = L["logit"]
        assert g[0, 2] == pytest.approx(math.log((1 - DEFAULT_EPS) / DEFAULT_EPS), rel=1e-9)
        assert np.all(g[1] == pytest.approx(math.log(DEFAULT_EPS / (1 - DEFAULT_EPS))))
        # inversion: the rule's sigmoid f(z) = 1 / (1 + exp(-(z - p)/s)) gives back w_j
        k = a.shape[0]
        z, w = L["z"][2:], L["w"][2:]
        f = 1.0 / (1.0 + np.exp(-(z - C[:k][None]) / C[k:][None]))
        np.testing.assert_allclose(f, np.repeat(w[:, :, None], 2, axis=2), rtol=1e-8)


@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
def test_least_squares_recovers_known_consequents(kind: str) -> None:
    rng = np.random.default_rng(1)
    a, b, C = random_model(rng, 5, 4, 3, kind)
    X = rng.uniform(0, 1, size=(400, 4))
    Y = direct_outputs(X, a, b, C, kind)
    C_hat = solve_consequents(X, Y, a, b, kind, ridge=0.0)
    np.testing.assert_allclose(C_hat, C, rtol=0, atol=1e-7)


@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
def test_jacobian_matches_finite_differences(kind: str) -> None:
    rng = np.random.default_rng(2)
    a, b, C = random_model(rng, 3, 2, 2, kind)
    X = rng.uniform(0, 1, size=(30, 2))
    J = premise_jacobian(X, a, b, C, kind)
    theta = np.concatenate([a.ravel(), b.ravel()])
    h = 1e-6
    J_fd = np.empty_like(J)
    for c in range(theta.size):
        tp, tm = theta.copy(), theta.copy()
        tp[c] += h
        tm[c] -= h
        op = direct_outputs(X, tp[:6].reshape(3, 2), tp[6:].reshape(3, 2), C, kind)
        om = direct_outputs(X, tm[:6].reshape(3, 2), tm[6:].reshape(3, 2), C, kind)
        J_fd[:, c] = ((op - om) / (2 * h)).ravel()
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("noise", [0.0, 0.02])
def test_lm_premises_agree_with_scipy_least_squares(noise: float) -> None:
    rng = np.random.default_rng(3)
    k, d = 2, 2
    a_true = np.array([[0.25, 0.3], [0.75, 0.7]])
    b_true = np.array([[0.35, 0.4], [0.45, 0.3]])
    C = np.array([[0.2, 1.0], [0.9, -0.5], [0.05, 0.1], [-0.08, 0.04]])
    X = rng.uniform(0, 1, size=(80, d))
    Y = direct_outputs(X, a_true, b_true, C, "tsukamoto")
    Y += noise * rng.standard_normal(Y.shape)
    a0 = a_true + rng.uniform(-0.05, 0.05, size=(k, d))
    b0 = b_true * rng.uniform(0.9, 1.1, size=(k, d))

    def residual(theta: np.ndarray) -> np.ndarray:
        a, b = theta[:4].reshape(k, d), theta[4:].reshape(k, d)
        return (direct_outputs(X, a, b, C, "tsukamoto") - Y).ravel()

    ref = least_squares(
        residual,
        np.concatenate([a0.ravel(), b0.ravel()]),
        method="lm",
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
    )
    ours = lm_premises(X, Y, a0, b0, C, "tsukamoto", max_iter=200)
    assert ours.converged
    assert np.all(np.diff(ours.history) < 0)  # every accepted step lowers the error
    sse_ref = float(ref.fun @ ref.fun)
    assert ours.sse == pytest.approx(sse_ref, rel=1e-8, abs=1e-20)
    np.testing.assert_allclose(ours.a, ref.x[:4].reshape(k, d), atol=1e-6)
    np.testing.assert_allclose(ours.b, ref.x[4:].reshape(k, d), atol=1e-6)
    if noise == 0.0:
        np.testing.assert_allclose(ours.a, a_true, atol=1e-7)
        np.testing.assert_allclose(ours.b, b_true, atol=1e-7)


def reduced_residual(
    X: np.ndarray, Y: np.ndarray, a: np.ndarray, b: np.ndarray, ridge: float
) -> np.ndarray:
    """``[o - Y; sqrt(ridge) C]`` with ``C`` the least squares of the direct model (numpy)."""
    k = a.shape[0]
    L = layer_outputs(X, a, b, np.zeros((2 * k, Y.shape[1])))
    Phi = np.hstack([L["wbar"], L["wbar"] * L["logit"]])
    A = np.vstack([Phi, math.sqrt(ridge) * np.eye(2 * k)])
    C = np.linalg.lstsq(A, np.vstack([Y, np.zeros((2 * k, Y.shape[1]))]), rcond=None)[0]
    r = (direct_outputs(X, a, b, C, "tsukamoto") - Y).ravel()
    return np.concatenate([r, math.sqrt(ridge) * C.ravel()]) if ridge > 0 else r


@pytest.mark.parametrize("ridge", [0.0, 1e-3])
def test_varpro_gradient_matches_finite_differences(ridge: float) -> None:
    # Kaufman's Jacobian drops a term orthogonal to the residual: J^T r is still the exact
    # gradient of the reduced objective |r(theta)|^2 / 2
    rng = np.random.default_rng(6)
    a, b, C = random_model(rng, 3, 2, 2, "tsukamoto")
    X = rng.uniform(0, 1, size=(40, 2))
    Y = direct_outputs(X, a, b, C, "tsukamoto") + 0.05 * rng.standard_normal((40, 2))
    a1, b1 = a + rng.uniform(-0.1, 0.1, a.shape), b * rng.uniform(0.8, 1.2, b.shape)
    J, r = varpro_jacobian(X, Y, a1, b1, ridge=ridge)
    np.testing.assert_allclose(r, reduced_residual(X, Y, a1, b1, ridge), atol=1e-12)
    theta = np.concatenate([a1.ravel(), b1.ravel()])

    def f(t: np.ndarray) -> float:
        res = reduced_residual(X, Y, t[:6].reshape(3, 2), t[6:].reshape(3, 2), ridge)
        return 0.5 * float(res @ res)

    h = 1e-6
    grad_fd = np.array(
        [(f(theta + h * e) - f(theta - h * e)) / (2 * h) for e in np.eye(theta.size)]
    )
    np.testing.assert_allclose(J.T @ r, grad_fd, rtol=1e-5, atol=1e-9)


@pytest.mark.parametrize("ridge", [0.0, 1e-4])
def test_lm_varpro_agrees_with_scipy_least_squares(ridge: float) -> None:
    rng = np.random.default_rng(7)
    k, d = 2, 2
    a_true = np.array([[0.25, 0.3], [0.75, 0.7]])
    b_true = np.array([[0.35, 0.4], [0.45, 0.3]])
    C = np.array([[0.2, 1.0], [0.9, -0.5], [0.05, 0.1], [-0.08, 0.04]])
    X = rng.uniform(0, 1, size=(80, d))
    Y = direct_outputs(X, a_true, b_true, C, "tsukamoto") + 0.02 * rng.standard_normal((80, 2))
    a0 = a_true + rng.uniform(-0.05, 0.05, size=(k, d))
    b0 = b_true * rng.uniform(0.9, 1.1, size=(k, d))

    def residual(theta: np.ndarray) -> np.ndarray:
        return reduced_residual(X, Y, theta[:4].reshape(k, d), theta[4:].reshape(k, d), ridge)

    ref = least_squares(
        residual,
        np.concatenate([a0.ravel(), b0.ravel()]),
        method="lm",
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
    )
    ours = lm_varpro(X, Y, a0, b0, ridge=ridge, max_iter=200)
    assert ours.converged
    assert np.all(np.diff(ours.history) < 0)
    assert ours.sse == pytest.approx(float(ref.fun @ ref.fun), rel=1e-8)
    np.testing.assert_allclose(ours.a, ref.x[:4].reshape(k, d), atol=1e-6)
    np.testing.assert_allclose(ours.b, ref.x[4:].reshape(k, d), atol=1e-6)


def synthetic(rng: np.random.Generator, n: int, noise: float = 0.0) -> tuple[np.ndarray, ...]:
    X = rng.uniform(0, 1, size=(n, 3))
    Y = np.column_stack(
        [
            np.sin(3 * X[:, 0]) * X[:, 1],
            np.cos(2 * X[:, 1]) + X[:, 2] ** 2,
            np.tanh(2 * X[:, 0] - X[:, 2]),
        ]
    )
    Y = (Y + 1.0) / 2.5 + noise * rng.standard_normal(Y.shape)
    return X, Y


@pytest.fixture(scope="module")
def problem() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(4)
    X, Y = synthetic(rng, 300)
    Xc, Yc = synthetic(rng, 100)
    sc = SubtractiveClustering(radius=0.5).fit(np.hstack([X, Y]))
    return {"X": X, "Y": Y, "Xc": Xc, "Yc": Yc, "C": sc.centers_, "S": sc.sigmas_}


@pytest.mark.parametrize("step", ["varpro", "alternating"])
@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
def test_training_lowers_the_error(problem: dict[str, np.ndarray], kind: str, step: str) -> None:
    P = problem
    a0, b0 = premises_from_clusters(P["C"], P["S"], 3)
    C0 = solve_consequents(P["X"], P["Y"], a0, b0, kind, ridge=0.0)
    rms0 = float(np.sqrt(np.mean((layer_outputs(P["X"], a0, b0, C0, kind)["o"] - P["Y"]) ** 2)))
    # without ridge the objective is the training error: epochs never raise it
    model = NeFuMOP(consequent=kind, epochs=15, ridge=0.0, premise_step=step).fit(
        P["X"], P["Y"], P["C"], P["S"]
    )
    train = model.history_[:, 0]
    assert np.all(np.diff(train) <= 1e-15)
    assert train[-1] < 0.7 * rms0
    assert model.best_epoch_ == model.n_epochs_  # no checking data: no selection, the last
    assert model.rms(P["X"], P["Y"]) == pytest.approx(train[-1], rel=1e-10)
    np.testing.assert_allclose(model.predict(P["X"]), model.layers(P["X"])["o"], rtol=1e-12)
    assert model.n_rules_ == P["C"].shape[0]
    assert np.all(np.isnan(model.history_[:, 1]))


@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
def test_varpro_trains_faster_than_alternating(problem: dict[str, np.ndarray], kind: str) -> None:
    P = problem
    rms = {
        step: NeFuMOP(consequent=kind, epochs=15, premise_step=step)
        .fit(P["X"], P["Y"], P["C"], P["S"])
        .history_[-1, 0]
        for step in ("varpro", "alternating")
    }
    assert rms["varpro"] < 0.5 * rms["alternating"]  # measured: 1/8 and 1/40


def test_checking_data_select_the_epoch_and_never_alter_training(
    problem: dict[str, np.ndarray],
) -> None:
    P = problem
    rng = np.random.default_rng(5)
    Yn = P["Y"] + 0.05 * rng.standard_normal(P["Y"].shape)  # noisy: training overfits
    seen: list[tuple[int, float, float, float]] = []
    with_check = NeFuMOP(epochs=12, callback=lambda *r: seen.append(r)).fit(
        P["X"], Yn, P["C"], P["S"], P["Xc"], P["Yc"]
    )
    without = NeFuMOP(epochs=12).fit(P["X"], Yn, P["C"], P["S"])
    np.testing.assert_array_equal(with_check.history_[:, 0], without.history_[:, 0])
    check = with_check.history_[:, 1]
    best = with_check.best_epoch_
    assert best == int(np.argmin(check)) + 1
    assert best < with_check.n_epochs_  # the checking error rose after its minimum
    assert with_check.rms(P["Xc"], P["Yc"]) == pytest.approx(check[best - 1], rel=1e-10)
    assert without.best_epoch_ == without.n_epochs_
    assert [r[0] for r in seen] == list(range(1, with_check.n_epochs_ + 1))
    np.testing.assert_array_equal(np.array([r[1:] for r in seen]), with_check.history_)


def test_fit_nefumop_uses_the_config(problem: dict[str, np.ndarray]) -> None:
    P = problem
    cfg = TrainConfig(consequent="sugeno", epochs=3, lm_damping=0.1)
    calls: list[int] = []
    model = fit_nefumop(
        P["X"],
        P["Y"],
        P["Xc"],
        P["Yc"],
        P["C"],
        P["S"],
        cfg,
        callback=lambda e, *_: calls.append(e),
    )
    assert model.consequent == "sugeno"
    assert model.coef_ is not None
    assert model.coef_.shape == (P["C"].shape[0], 4, 3)
    assert model.history_[0, 2] == pytest.approx(0.1)  # the first step's damping
    assert calls == [1, 2, 3]


def test_premises_follow_the_subclust_width_convention() -> None:
    centers = np.array([[0.1, 0.2, 0.9], [0.5, 0.6, 0.3]])
    a, b = premises_from_clusters(centers, np.array([0.3, 0.2, 0.5]), 2)
    np.testing.assert_array_equal(a, centers[:, :2])
    # exp(-((x - a)/b)^2) == exp(-(x - a)^2 / (2 sigma^2))
    np.testing.assert_allclose(b, np.sqrt(2) * np.array([[0.3, 0.2], [0.3, 0.2]]))


def test_failure_paths(problem: dict[str, np.ndarray]) -> None:
    P = problem
    with pytest.raises(NotFittedError, match="not fitted"):
        NeFuMOP().predict(P["X"])
    with pytest.raises(ConfigError, match="consequent = 'mamdani'"):
        NeFuMOP(consequent="mamdani").fit(P["X"], P["Y"], P["C"], P["S"])
    with pytest.raises(ConfigError, match="epochs"):
        NeFuMOP(epochs=0).fit(P["X"], P["Y"], P["C"], P["S"])
    with pytest.raises(ConfigError, match="premise_step = 'newton'"):
        NeFuMOP(premise_step="newton").fit(P["X"], P["Y"], P["C"], P["S"])
    with pytest.raises(DataError, match="Y has 10 rows"):
        NeFuMOP().fit(P["X"], P["Y"][:10], P["C"], P["S"])
    with pytest.raises(DataError, match="both X_check and Y_check"):
        NeFuMOP().fit(P["X"], P["Y"], P["C"], P["S"], X_check=P["Xc"])
    with pytest.raises(DataError, match="sigmas has shape"):
        NeFuMOP().fit(P["X"], P["Y"], P["C"], P["S"][:2])
    model = NeFuMOP(epochs=1).fit(P["X"], P["Y"], P["C"], P["S"])
    with pytest.raises(DataError, match="expected 3"):
        model.predict(P["X"][:, :2])


def test_normalizer_round_trip_and_errors() -> None:
    rng = np.random.default_rng(6)
    X = rng.normal(size=(50, 3)) * [1.0, 100.0, 1e-3]
    norm = Normalizer().fit(X)
    Z = norm.transform(X)
    np.testing.assert_allclose(Z.min(axis=0), 0.0, atol=1e-15)
    np.testing.assert_allclose(Z.max(axis=0), 1.0)
    np.testing.assert_allclose(norm.inverse_transform(Z), X, rtol=1e-12)
    np.testing.assert_array_equal(Normalizer.from_bounds(*norm.bounds_).transform(X), Z)
    with pytest.raises(DataError, match="column 1 has no extent"):
        Normalizer().fit(np.array([[0.0, 2.0], [1.0, 2.0]]))
    with pytest.raises(NotFittedError):
        Normalizer().transform(X)


# --- baselines ----------------------------------------------------------------------------------


def test_ridge_recovers_a_linear_map() -> None:
    rng = np.random.default_rng(7)
    X = rng.normal(size=(100, 4))
    W, c = rng.normal(size=(4, 3)), rng.normal(size=3)
    model = RidgeRegressor(alpha=0.0).fit(X, X @ W + c)
    np.testing.assert_allclose(model.coef_, W, atol=1e-12)
    np.testing.assert_allclose(model.intercept_, c, atol=1e-12)
    assert model.predict(X[:5]).shape == (5, 3)
    assert RidgeRegressor().fit(X, X[:, 0]).predict(X).shape == (100,)


def test_knn_interpolates_its_training_points() -> None:
    rng = np.random.default_rng(8)
    X, Y = rng.uniform(size=(60, 3)), rng.normal(size=(60, 2))
    np.testing.assert_array_equal(KNNRegressor(n_neighbors=1).fit(X, Y).predict(X), Y)
    np.testing.assert_allclose(
        KNNRegressor(n_neighbors=4, weights="distance").fit(X, Y).predict(X), Y, atol=1e-12
    )
    P = KNNRegressor(n_neighbors=60).fit(X, Y).predict(X[:3])
    np.testing.assert_allclose(P, np.repeat(Y.mean(axis=0)[None], 3, axis=0))


def test_mlp_is_deterministic_and_learns(problem: dict[str, np.ndarray]) -> None:
    P = problem
    a = MLPRegressor(hidden=(16,), epochs=150, lr=2e-2, seed=3).fit(P["X"], P["Y"])
    b = MLPRegressor(hidden=(16,), epochs=150, lr=2e-2, seed=3).fit(P["X"], P["Y"])
    np.testing.assert_array_equal(a.predict(P["Xc"]), b.predict(P["Xc"]))
    rms = float(np.sqrt(np.mean((a.predict(P["Xc"]) - P["Yc"]) ** 2)))
    base = float(np.sqrt(np.mean((P["Y"].mean(axis=0) - P["Yc"]) ** 2)))
    assert rms < 0.2 * base
    assert a.loss_history_[-1] < a.loss_history_[0]
    lb = MLPRegressor(hidden=(8,), epochs=5, optimizer="lbfgs").fit(P["X"], P["Y"])
    assert lb.loss_history_[-1] < lb.loss_history_[0]
    with pytest.raises(NotFittedError):
        MLPRegressor().predict(P["X"])
    with pytest.raises(DataError, match="both X_check and Y_check"):
        MLPRegressor().fit(P["X"], P["Y"], X_check=P["Xc"])


def test_mlp_checking_data_select_the_step_and_never_alter_training(
    problem: dict[str, np.ndarray],
) -> None:
    P = problem
    rng = np.random.default_rng(8)
    Yn = P["Y"] + 0.1 * rng.standard_normal(P["Y"].shape)  # noisy: a wide net overfits
    kw = {"hidden": (64,), "epochs": 600, "lr": 2e-2, "check_every": 20}
    plain = MLPRegressor(**kw).fit(P["X"], Yn)
    checked = MLPRegressor(**kw).fit(P["X"], Yn, P["Xc"], P["Yc"])
    assert checked.loss_history_ == plain.loss_history_
    assert plain.best_step_ == 600
    assert checked.best_step_ % 20 == 0
    assert checked.best_step_ < 600

    def check_rms(m: MLPRegressor) -> float:
        return float(np.sqrt(np.mean((m.predict(P["Xc"]) - P["Yc"]) ** 2)))

    assert check_rms(checked) < check_rms(plain)
    # the kept weights are those of the kept step: retrain for exactly that many steps
    again = MLPRegressor(**{**kw, "epochs": checked.best_step_}).fit(P["X"], Yn)
    np.testing.assert_allclose(again.predict(P["Xc"]), checked.predict(P["Xc"]), rtol=1e-12)


def test_damping_scale_floors_premises_without_curvature() -> None:
    """A premise of a rule that fires on almost no sample has ~0 curvature; Marquardt's
    ``diag(J^T J)`` scaling must still damp it, or every trial step flings it (its width
    below the floor: all steps rejected, the damping runs to ~1e6 and training stalls, as
    measured on the seed-2025 data set)."""
    import torch

    from pkmpipe.fuzzy import nefumop as nf

    A = torch.diag(torch.tensor([5.6e3, 1.0, 1.7e-9], dtype=torch.float64))
    scale = nf._damping_scale(A)
    assert float(scale[0]) == 5.6e3
    assert float(scale[1]) == 1.0
    assert float(scale[2]) >= 1e-4 * 5.6e3
    # the damped step on the flat coordinate stays bounded at a modest damping
    grad = torch.tensor([0.0, 0.0, 1e-3], dtype=torch.float64)
    step = torch.linalg.solve(A + 1e-2 * torch.diag(scale), grad)
    assert abs(float(step[2])) < 1.0  # unfloored (1e-12): ~6e5


@pytest.mark.parametrize("kind", ["tsukamoto", "sugeno"])
@pytest.mark.parametrize("ridge", [0.0, 1e-3])
@pytest.mark.parametrize("collinear", [False, True])
def test_structured_gauss_newton_matches_the_dense_projected_jacobian(
    kind: str, ridge: float, collinear: bool
) -> None:
    """Training never forms Kaufman's Jacobian: its Gauss–Newton matrix and gradient are
    ``sum_q (J_q^T J_q - T_q^T T_q)`` and ``sum_q J_q^T R_q`` from the held-consequents
    Jacobian. They must equal ``J_K^T J_K`` and ``J_K^T r`` of :func:`varpro_jacobian`
    (ridge rows included), and, unprojected, ``J^T J`` and ``J^T r`` of
    :func:`premise_jacobian`; ``collinear`` duplicates a rule (without ridge: the SVD
    basis)."""
    import torch

    from pkmpipe.fuzzy import nefumop as nf

    rng = np.random.default_rng(11)
    k, d, m, n = 4, 3, 3, 60
    a, b, C = random_model(rng, k, d, m, kind)
    if collinear:
        a[1], b[1] = a[0], b[0]
    X = rng.uniform(0, 1, size=(n, d))
    Y = direct_outputs(X, a, b, C, kind) + 0.05 * rng.standard_normal((n, m))

    J_K, r = varpro_jacobian(X, Y, a, b, kind, ridge)
    core = nf._Core(X, kind, DEFAULT_EPS)
    ta, tb, tY = (torch.from_numpy(v) for v in (a, b, Y))
    sol = core.solve(ta, tb, tY, ridge)
    _, Jt = core.jacobian_t(ta, tb, sol.C, sol.terms)
    A, grad = nf._gauss_newton(Jt, sol.residual, sol.Q_top)
    dense_A, dense_g = J_K.T @ J_K, J_K.T @ r
    assert torch.equal(A, A.T)
    np.testing.assert_allclose(A.numpy(), dense_A, rtol=0, atol=1e-11 * np.abs(dense_A).max())
    np.testing.assert_allclose(grad.numpy(), dense_g, rtol=0, atol=1e-11 * np.abs(dense_g).max())
    # the projection matters here: J_K^T J_K is far from the unprojected Gram
    J = premise_jacobian(X, a, b, sol.C.numpy(), kind)
    assert np.abs(J.T @ J - dense_A).max() > 1e-3 * np.abs(dense_A).max()

    A0, g0 = nf._gauss_newton(Jt, sol.residual)
    r0 = sol.residual.numpy().ravel()
    np.testing.assert_allclose(A0.numpy(), J.T @ J, rtol=0, atol=1e-12 * np.abs(J.T @ J).max())
    np.testing.assert_allclose(g0.numpy(), J.T @ r0, rtol=0, atol=1e-12 * np.abs(J.T @ r0).max())
