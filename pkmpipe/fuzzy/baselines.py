"""Baseline regressors for comparison with NeFuMOP: an MLP (torch), k-NN, linear ridge and
thin-plate-spline interpolation.

Same contract as the other estimators: the constructor stores hyperparameters; ``fit(X, Y)``
(``X`` (n, d), ``Y`` (n, m) or (n,)) validates and returns ``self``; ``predict(X)`` returns
``(n, m)`` (or ``(n,)`` if fitted on a 1-D ``Y``). Units are whatever the caller uses
(normalized, for comparison with NeFuMOP's RMS). The k-NN, MLP and RBF regressors also give
their fitted state as plain arrays (``state()``, ``from_state(arrays)``), so that a fitted model
is saved without pickle; prediction is numpy.
"""

from __future__ import annotations

import itertools
import math
from typing import Any, Self

import numpy as np
from scipy.spatial import cKDTree

from pkmpipe.exceptions import ConfigError, DataError, NotFittedError
from pkmpipe.fuzzy._validate import as_matrix as _matrix

__all__ = ["KNNRegressor", "MLPRegressor", "RBFRegressor", "RidgeRegressor"]


class _Base:
    """Input/output validation shared by the baselines."""

    def _fit_arrays(self, X: Any, Y: Any) -> tuple[np.ndarray, np.ndarray]:
        Xa = _matrix("X", X)
        Ya = np.asarray(Y, dtype=np.float64)
        self._ravel = Ya.ndim == 1
        if self._ravel:
            Ya = Ya[:, None]
        Ya = _matrix("Y", Ya, nrows=Xa.shape[0])
        self.n_inputs_ = Xa.shape[1]
        self.n_outputs_ = Ya.shape[1]
        return Xa, Ya

    def _predict_arrays(self, X: Any) -> np.ndarray:
        if not hasattr(self, "n_inputs_"):
            raise NotFittedError(f"{type(self).__name__} is not fitted yet: call fit(X, Y) first")
        return _matrix("X", X, ncols=self.n_inputs_)

    def _out(self, P: np.ndarray) -> np.ndarray:
        return P[:, 0] if self._ravel else P


class RidgeRegressor(_Base):
    """Linear least squares with an unpenalized intercept and a ridge weight ``alpha``."""

    def __init__(self, alpha: float = 1e-8) -> None:
        self.alpha = alpha

    def fit(self, X: Any, Y: Any) -> Self:
        if not (math.isfinite(self.alpha) and self.alpha >= 0.0):
            raise ConfigError(f"alpha = {self.alpha} is not allowed: it must be >= 0")
        Xa, Ya = self._fit_arrays(X, Y)
        xm, ym = Xa.mean(axis=0), Ya.mean(axis=0)
        A, B = Xa - xm, Ya - ym
        if self.alpha > 0.0:
            d = A.shape[1]
            A = np.vstack([A, math.sqrt(self.alpha) * np.eye(d)])
            B = np.vstack([B, np.zeros((d, B.shape[1]))])
        self.coef_ = np.linalg.lstsq(A, B, rcond=None)[0]  # (d, m)
        self.intercept_ = ym - xm @ self.coef_
        return self

    def predict(self, X: Any) -> np.ndarray:
        Xa = self._predict_arrays(X)
        return self._out(Xa @ self.coef_ + self.intercept_)


class KNNRegressor(_Base):
    """k-nearest-neighbour regression (Euclidean, ``scipy.spatial.cKDTree``).

    ``weights="uniform"`` averages the neighbours; ``"distance"`` weights them by ``1/d``
    (an exact match takes its own value).
    """

    def __init__(self, n_neighbors: int = 5, weights: str = "uniform") -> None:
        self.n_neighbors = n_neighbors
        self.weights = weights

    def fit(self, X: Any, Y: Any) -> Self:
        if self.weights not in ("uniform", "distance"):
            raise ConfigError(
                f"weights = {self.weights!r} is not allowed; allowed: uniform, distance"
            )
        if int(self.n_neighbors) < 1:
            raise ConfigError(f"n_neighbors = {self.n_neighbors} must be at least 1")
        Xa, Ya = self._fit_arrays(X, Y)
        self._tree = cKDTree(Xa)
        self._Y = Ya
        return self

    def predict(self, X: Any) -> np.ndarray:
        Xa = self._predict_arrays(X)
        k = min(int(self.n_neighbors), self._Y.shape[0])
        dist, idx = self._tree.query(Xa, k=k)
        dist, idx = dist.reshape(len(Xa), k), idx.reshape(len(Xa), k)
        Yn = self._Y[idx]  # (n, k, m)
        if self.weights == "uniform":
            return self._out(Yn.mean(axis=1))
        exact = dist <= 0.0
        w = np.where(exact, 1.0, 0.0)
        has_exact = exact.any(axis=1)
        with np.errstate(divide="ignore"):
            w[~has_exact] = 1.0 / dist[~has_exact]
        w /= w.sum(axis=1, keepdims=True)
        return self._out(np.einsum("nk,nkm->nm", w, Yn))

    def state(self) -> dict[str, np.ndarray]:
        """The fitted state as plain arrays (see :meth:`from_state`)."""
        if not hasattr(self, "_tree"):
            raise NotFittedError("KNNRegressor is not fitted yet: call fit(X, Y) first")
        return {
            "X": np.asarray(self._tree.data),
            "Y": self._Y,
            "n_neighbors": np.asarray(int(self.n_neighbors)),
            "distance_weights": np.asarray(self.weights == "distance"),
            "ravel": np.asarray(self._ravel),
        }

    @classmethod
    def from_state(cls, a: dict[str, np.ndarray]) -> KNNRegressor:
        """The regressor of :meth:`state` (refitted on the same data: the tree is rebuilt)."""
        out = cls(int(a["n_neighbors"]), "distance" if bool(a["distance_weights"]) else "uniform")
        Y = a["Y"][:, 0] if bool(a["ravel"]) else a["Y"]
        return out.fit(a["X"], Y)


class MLPRegressor(_Base):
    """Fully connected tanh network trained full-batch (torch, CPU, float64, deterministic).

    Inputs and outputs are standardized internally with the training data's mean and
    standard deviation; weights start from a seeded generator (no global torch state).
    With checking data (``fit(X, Y, X_check, Y_check)``) the weights kept are those of the
    step with the lowest checking error, evaluated every ``check_every`` steps: the same
    model selection as NeFuMOP's (MATLAB ``anfis``); the checking data never alter a step.

    Parameters
    ----------
    hidden : tuple of int
        Hidden layer widths.
    epochs : int
        Full-batch optimizer steps (Adam) or outer iterations (L-BFGS, 20 inner each).
    lr : float
        Adam learning rate (ignored by L-BFGS, which uses a strong-Wolfe line search).
    weight_decay : float
        L2 penalty on the weights, in the standardized units.
    optimizer : {"adam", "lbfgs"}
        Full-batch Adam (default) or ``torch.optim.LBFGS`` with a strong-Wolfe line search.
    check_every : int
        Steps between evaluations of the checking error (Adam; L-BFGS checks every outer
        iteration).
    seed : int

    Attributes
    ----------
    loss_history_ : list of float
        Training loss (standardized units) per step.
    best_step_ : int
        1-based step whose weights were kept (the last one without checking data).
    """

    def __init__(
        self,
        hidden: tuple[int, ...] = (32, 32),
        epochs: int = 2000,
        lr: float = 1e-2,
        weight_decay: float = 0.0,
        optimizer: str = "adam",
        check_every: int = 10,
        seed: int = 0,
    ) -> None:
        self.hidden = hidden
        self.epochs = epochs
        self.lr = lr
        self.weight_decay = weight_decay
        self.optimizer = optimizer
        self.check_every = check_every
        self.seed = seed

    def fit(self, X: Any, Y: Any, X_check: Any = None, Y_check: Any = None) -> Self:
        import torch

        from pkmpipe.threads import torch_single_thread

        if self.optimizer not in ("adam", "lbfgs"):
            raise ConfigError(
                f"optimizer = {self.optimizer!r} is not allowed; allowed: adam, lbfgs"
            )
        if (
            int(self.epochs) < 1
            or int(self.check_every) < 1
            or any(int(h) < 1 for h in self.hidden)
        ):
            raise ConfigError(
                f"epochs = {self.epochs}, check_every = {self.check_every} and hidden = "
                f"{self.hidden} must be positive integers"
            )
        if (X_check is None) != (Y_check is None):
            raise DataError("give both X_check and Y_check, or neither")
        Xa, Ya = self._fit_arrays(X, Y)
        check = None
        if X_check is not None:
            Xc = _matrix("X_check", X_check, ncols=Xa.shape[1])
            Yc = np.asarray(Y_check, dtype=np.float64).reshape(len(Xc), -1)
            Yc = _matrix("Y_check", Yc, ncols=Ya.shape[1])
        self._xm, self._xs = Xa.mean(axis=0), _std(Xa)
        self._ym, self._ys = Ya.mean(axis=0), _std(Ya)
        Xt = torch.from_numpy((Xa - self._xm) / self._xs)
        Yt = torch.from_numpy((Ya - self._ym) / self._ys)
        if X_check is not None:
            check = (
                torch.from_numpy((Xc - self._xm) / self._xs),
                torch.from_numpy((Yc - self._ym) / self._ys),
            )

        gen = torch.Generator().manual_seed(int(self.seed))
        sizes = [Xa.shape[1], *map(int, self.hidden), Ya.shape[1]]
        params: list[torch.Tensor] = []
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default init
            W = (torch.rand(fan_in, fan_out, generator=gen, dtype=torch.float64) * 2 - 1) * bound
            b = (torch.rand(fan_out, generator=gen, dtype=torch.float64) * 2 - 1) * bound
            params += [W.requires_grad_(), b.requires_grad_()]

        def loss_fn() -> torch.Tensor:
            r = _mlp_forward(params, Xt) - Yt
            loss = (r * r).mean()
            if self.weight_decay > 0.0:
                loss = loss + self.weight_decay * sum((W * W).sum() for W in params[::2])
            return loss

        self.loss_history_: list[float] = []
        # output scales, so the checking error is the RMS in the caller's units
        ys2 = torch.from_numpy(self._ys**2)
        best: tuple[float, int, list[torch.Tensor]] | None = None

        def consider(step: int) -> None:
            nonlocal best
            if check is None:
                return
            with torch.no_grad():
                r = _mlp_forward(params, check[0]) - check[1]
                err = float(((r * r) * ys2).mean())
            if best is None or err < best[0]:
                best = (err, step, [p.detach().clone() for p in params])

        with torch_single_thread():
            if self.optimizer == "adam":
                # Plain full-batch Adam (Kingma & Ba, default betas), written out: the first
                # use of torch.optim costs seconds of imports.
                lr, b1, b2, tiny = float(self.lr), 0.9, 0.999, 1e-8
                m1 = [torch.zeros_like(p) for p in params]
                m2 = [torch.zeros_like(p) for p in params]
                for step in range(1, int(self.epochs) + 1):
                    loss = loss_fn()
                    grads = torch.autograd.grad(loss, params)
                    with torch.no_grad():
                        for p, g, u, v in zip(params, grads, m1, m2, strict=True):
                            u.mul_(b1).add_(g, alpha=1 - b1)
                            v.mul_(b2).addcmul_(g, g, value=1 - b2)
                            denom = (v / (1 - b2**step)).sqrt_().add_(tiny)
                            p.addcdiv_(u, denom, value=-lr / (1 - b1**step))
                    self.loss_history_.append(float(loss.detach()))
                    if step % int(self.check_every) == 0 or step == int(self.epochs):
                        consider(step)
            else:
                lbfgs = torch.optim.LBFGS(params, max_iter=20, line_search_fn="strong_wolfe")

                def closure() -> torch.Tensor:
                    lbfgs.zero_grad()
                    loss = loss_fn()
                    loss.backward()
                    return loss

                for step in range(1, int(self.epochs) + 1):
                    self.loss_history_.append(float(lbfgs.step(closure).detach()))
                    consider(step)
        self.best_step_ = int(self.epochs)
        if best is not None:
            _, self.best_step_, kept = best
            params = kept
        self._weights = [p.detach().numpy().copy() for p in params]
        return self

    def state(self) -> dict[str, np.ndarray]:
        """The fitted state as plain arrays (see :meth:`from_state`)."""
        if not hasattr(self, "_weights"):
            raise NotFittedError("MLPRegressor is not fitted yet: call fit(X, Y) first")
        out = {f"w{i}": w for i, w in enumerate(self._weights)}
        out.update(
            xm=self._xm, xs=self._xs, ym=self._ym, ys=self._ys, ravel=np.asarray(self._ravel)
        )
        return out

    @classmethod
    def from_state(cls, a: dict[str, np.ndarray]) -> MLPRegressor:
        """The fitted regressor of :meth:`state` (its hyperparameters are not kept)."""
        out = cls()
        n = len([k for k in a if k.startswith("w") and k[1:].isdigit()])
        out._weights = [np.asarray(a[f"w{i}"], dtype=np.float64) for i in range(n)]
        out._xm, out._xs, out._ym, out._ys = a["xm"], a["xs"], a["ym"], a["ys"]
        out._ravel = bool(a["ravel"])
        out.n_inputs_, out.n_outputs_ = int(out._xm.size), int(out._ym.size)
        return out

    def predict(self, X: Any) -> np.ndarray:
        Xa = self._predict_arrays(X)
        h = (Xa - self._xm) / self._xs
        for i in range(0, len(self._weights) - 2, 2):
            h = np.tanh(h @ self._weights[i] + self._weights[i + 1])
        out = h @ self._weights[-2] + self._weights[-1]
        return self._out(out * self._ys + self._ym)


class RBFRegressor(_Base):
    """Thin-plate spline interpolation with smoothing, input scales learned by leave-one-out.

    The inputs are mapped into the unit box (the training data's bounds) and multiplied by one
    scale per input; the model is ``f(x) = Σ_i c_i φ(|x - x_i|) + a_0 + aᵀx`` with
    ``φ(r) = r² log r``, ``(K + λ I) c + P a = Y``, ``Pᵀ c = 0`` (``P = [1, x]``; the smoothed
    thin-plate spline of :class:`scipy.interpolate.RBFInterpolator`), one column of
    coefficients per output. The scales and ``λ`` are chosen by coordinate search over
    :attr:`scale_grid` and :attr:`smoothing_grid` for the least leave-one-out error, computed
    in closed form (Rippa 1999: the residual of the point left out is ``c_i / (M⁻¹)_ii``), in
    the units of ``Y`` (mean square over every output). A scale near zero says an input does
    not matter (the thin-plate spline with a linear tail is invariant to one common scale).

    Parameters
    ----------
    scale_grid, smoothing_grid : tuple of float
        Candidate scales (relative to the unit box) and smoothing weights ``λ``.
    sweeps : int
        Rounds of the coordinate search.
    max_select : int
        At most this many training rows (an evenly spaced subset) enter the selection; the
        final fit uses all.

    Attributes
    ----------
    scales_ : ndarray of shape (d,)
    smoothing_ : float
    loo_rms_ : float
        Leave-one-out RMS error of the selection (units of ``Y``).
    """

    def __init__(
        self,
        scale_grid: tuple[float, ...] = (0.01, 0.1, 0.3, 1.0, 3.0),
        smoothing_grid: tuple[float, ...] = (1e-4, 1e-3, 1e-2),
        sweeps: int = 2,
        max_select: int = 1000,
    ) -> None:
        self.scale_grid = scale_grid
        self.smoothing_grid = smoothing_grid
        self.sweeps = sweeps
        self.max_select = max_select

    def fit(self, X: Any, Y: Any) -> Self:
        Xa, Ya = self._fit_arrays(X, Y)
        n, d = Xa.shape
        if n < d + 2:
            raise DataError(f"RBFRegressor needs at least {d + 2} rows for {d} inputs; got {n}")
        lo, hi = Xa.min(axis=0), Xa.max(axis=0)
        self._lo, self._span = lo, np.where(hi > lo, hi - lo, 1.0)
        U = (Xa - self._lo) / self._span
        sub = np.unique(np.linspace(0, n - 1, min(n, int(self.max_select))).astype(int))
        scales, lam = np.ones(d), float(self.smoothing_grid[len(self.smoothing_grid) // 2])
        best = _tps_loo(U[sub] * scales, Ya[sub], lam)
        for _ in range(int(self.sweeps)):
            for j in range(d):
                for s in self.scale_grid:
                    trial = scales.copy()
                    trial[j] = s
                    err = _tps_loo(U[sub] * trial, Ya[sub], lam)
                    if err < best:
                        best, scales = err, trial
            for lam_t in self.smoothing_grid:
                err = _tps_loo(U[sub] * scales, Ya[sub], lam_t)
                if err < best:
                    best, lam = err, float(lam_t)
        self.scales_, self.smoothing_, self.loo_rms_ = scales, lam, float(np.sqrt(best))
        self._centers = U * scales
        self._coef, self._poly = _tps_solve(self._centers, Ya, lam)
        self._prepare()
        return self

    def predict(self, X: Any) -> np.ndarray:
        Xa = self._predict_arrays(X)
        Z = (Xa - self._lo) * self._inv
        return self._out(_tps_eval(Z, self._centers, self._coef, self._poly, self._cc))

    def _prepare(self) -> None:
        """What every prediction reuses: ``scales / span`` and the centres' squared norms."""
        self._inv = self.scales_ / self._span
        self._cc = (self._centers * self._centers).sum(1)

    def state(self) -> dict[str, np.ndarray]:
        """The fitted state as plain arrays (see :meth:`from_state`)."""
        if not hasattr(self, "_coef"):
            raise NotFittedError("RBFRegressor is not fitted yet: call fit(X, Y) first")
        return {
            "lo": self._lo,
            "span": self._span,
            "scales": self.scales_,
            "centers": self._centers,
            "coef": self._coef,
            "poly": self._poly,
            "smoothing": np.asarray(self.smoothing_),
            "loo_rms": np.asarray(self.loo_rms_),
            "ravel": np.asarray(self._ravel),
        }

    @classmethod
    def from_state(cls, a: dict[str, np.ndarray]) -> RBFRegressor:
        out = cls()
        out._lo, out._span, out.scales_ = a["lo"], a["span"], a["scales"]
        out._centers, out._coef, out._poly = a["centers"], a["coef"], a["poly"]
        out.smoothing_, out.loo_rms_ = float(a["smoothing"]), float(a["loo_rms"])
        out._ravel = bool(a["ravel"])
        out.n_inputs_, out.n_outputs_ = int(out._lo.size), int(out._coef.shape[1])
        out._prepare()
        return out


def _tps(r2: np.ndarray) -> np.ndarray:
    """``φ(r) = r² log r`` from squared distances (0 at r = 0: the tiny floor's log is finite,
    and times zero gives zero)."""
    return np.asarray(0.5 * r2 * np.log(np.maximum(r2, 1e-300)))


def _sq_dist(A: np.ndarray, B: np.ndarray, BB: np.ndarray | None = None) -> np.ndarray:
    """Squared distances ``(len(A), len(B))`` by one matrix product (``BB``: ``|B_j|²``)."""
    BB = (B * B).sum(1) if BB is None else BB
    d2 = (A * A).sum(1)[:, None] + BB[None, :] - 2.0 * A @ B.T
    return np.maximum(d2, 0.0)


def _tps_system(Z: np.ndarray, lam: float) -> np.ndarray:
    n, d = Z.shape
    P = np.hstack([np.ones((n, 1)), Z])
    M = np.zeros((n + d + 1, n + d + 1))
    M[:n, :n] = _tps(_sq_dist(Z, Z)) + lam * np.eye(n)
    M[:n, n:] = P
    M[n:, :n] = P.T
    return M


def _tps_solve(Z: np.ndarray, Y: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray]:
    n, d = Z.shape
    rhs = np.vstack([Y, np.zeros((d + 1, Y.shape[1]))])
    sol = np.linalg.solve(_tps_system(Z, lam), rhs)
    return sol[:n], sol[n:]


def _tps_loo(Z: np.ndarray, Y: np.ndarray, lam: float) -> float:
    """Mean squared leave-one-out error of the smoothed thin-plate spline (Rippa's formula)."""
    n = Z.shape[0]
    try:
        Minv = np.linalg.inv(_tps_system(Z, lam))
    except np.linalg.LinAlgError:
        return math.inf
    c = Minv[:n, :n] @ Y
    e = c / np.diag(Minv)[:n, None]
    return float(np.mean(e * e))


def _tps_eval(
    Z: np.ndarray,
    centers: np.ndarray,
    coef: np.ndarray,
    poly: np.ndarray,
    cc: np.ndarray | None = None,
) -> np.ndarray:
    K = _tps(_sq_dist(Z, centers, cc))
    out = K @ coef
    out += Z @ poly[1:]
    out += poly[0]
    return np.asarray(out)


def _mlp_forward(params: list[Any], X: Any) -> Any:
    import torch

    h = X
    for i in range(0, len(params) - 2, 2):
        h = torch.tanh(h @ params[i] + params[i + 1])
    return h @ params[-2] + params[-1]


def _std(A: np.ndarray) -> np.ndarray:
    s = A.std(axis=0)
    return np.where(s > 0.0, s, 1.0)
