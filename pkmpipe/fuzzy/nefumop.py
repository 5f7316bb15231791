"""NeFuMOP: the six-layer neuro-fuzzy model of SPEC §7 and its hybrid LSE / Levenberg–Marquardt
training.

Layers, for normalized inputs ``x`` of shape ``(d,)`` and ``k`` rules:

1. inputs ``x``;
2. Gaussian memberships ``mu_ji = exp(-((x_i - a_ji) / b_ji)^2)``;
3. product rule strengths ``w_j = prod_i mu_ji``, kept as ``log w_j`` (no underflow);
4. normalized strengths ``wbar_j = w_j / sum_l w_l`` (a softmax of ``log w``);
5. Tsukamoto inversion ``z_j = p_j + s_j ln(w_j / (1 - w_j))``, ``w_j`` clipped into
   ``[eps, 1 - eps]``; or, for the first-order Sugeno variant, ``z_j = c_j0 + c_j . x``;
6. output ``o = sum_j wbar_j z_j``, one set of consequents per output.

The output is linear in the consequents, so each training epoch (a) solves them by least
squares for the current premises (``a``, ``b``), then (b) takes one Levenberg–Marquardt step on
the premises (analytic Jacobian, adaptive damping). Two premise steps are available:

- ``"varpro"`` (default): variable projection (Golub & Pereyra 1973, with Kaufman's 1975
  Jacobian). LM works on the premises of the *reduced* problem, the consequents eliminated
  by the least squares: the Jacobian is the held-consequents one projected off the range of
  the consequent features, and a trial step is judged with its own least-squares
  consequents. The model at an epoch's end is its LM premises with their LSE consequents.
- ``"alternating"``: the LM step with the consequents of the epoch's LSE held (block
  coordinate descent; slower: each half ignores how the other would respond).

The objective (residual sum of squares plus the ridge term) never rises from one epoch to
the next. The model
of the epoch with the lowest checking RMS is kept (MATLAB ``anfis`` semantics); without
checking data nothing is selected: the final epoch's model is kept (the objective's lowest).

Everything here works in normalized units: the caller maps inputs and outputs with a
:class:`Normalizer` fitted on the training split. Torch (CPU, float64) stays behind
``fit``; ``predict`` is numpy.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Self, TypeVar

import numpy as np
import torch

from pkmpipe.config import TrainConfig
from pkmpipe.exceptions import ConfigError, DataError, NotFittedError
from pkmpipe.fuzzy._validate import as_matrix as _matrix
from pkmpipe.threads import torch_single_thread

__all__ = [
    "DEFAULT_EPS",
    "KINDS",
    "PREMISE_STEPS",
    "LMResult",
    "NeFuMOP",
    "Normalizer",
    "fit_nefumop",
    "layer_outputs",
    "lm_premises",
    "lm_varpro",
    "premise_jacobian",
    "premises_from_clusters",
    "solve_consequents",
    "varpro_jacobian",
]

KINDS = ("tsukamoto", "sugeno")
PREMISE_STEPS = ("varpro", "alternating")
DEFAULT_EPS = 1e-6
"""Rule strengths are clipped into ``[eps, 1 - eps]`` before the Tsukamoto inversion."""

Callback = Callable[[int, float, float, float], object]
_Best = tuple[float, int, "torch.Tensor", "torch.Tensor", "torch.Tensor"]

# Levenberg–Marquardt damping schedule (MATLAB trainlm's factors) and a floor on the widths.
_LAM_DEC, _LAM_INC, _LAM_MIN, _LAM_MAX = 0.1, 10.0, 1e-15, 1e10
_B_MIN = 1e-4
# Marquardt's scaling diag(J^T J) is floored at this fraction of its largest entry: a premise
# of a rule that fires on no sample (centre pushed off the data) has almost no curvature, so
# unfloored (1e-12) its damping vanishes, every trial step flings its width below _B_MIN and
# is rejected, and the damping climbs to ~1e6 where the whole step stalls (measured on the
# seed-2025 data set, state+goal: training RMS 0.108 from epoch 6 on; floored: 0.056).
_SCALE_REL = 1e-4
_CHUNK = 8192


# --- normalization ----------------------------------------------------------------------------


class Normalizer:
    """Min–max scaling of each column into ``[0, 1]`` with bounds from the data it is fitted on.

    Attributes
    ----------
    min_, max_ : ndarray of shape (d,)
        Column bounds (the training split's), in the data's units.
    """

    def fit(self, X: np.ndarray) -> Self:
        """Take the column bounds of ``X`` (shape ``(n, d)``); returns ``self``."""
        A = _matrix("X", X)
        self._set(A.min(axis=0), A.max(axis=0))
        return self

    @classmethod
    def from_bounds(cls, lo: np.ndarray, hi: np.ndarray) -> Normalizer:
        """A fitted normalizer with the given column minima and maxima (shape ``(d,)``)."""
        out = cls()
        out._set(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        return out

    @property
    def bounds_(self) -> np.ndarray:
        """``[min_, max_]``, shape ``(2, d)``."""
        self._check()
        return np.stack([self.min_, self.max_])

    def transform(self, X: np.ndarray) -> np.ndarray:
        """``(X - min) / (max - min)``, shape ``(n, d)`` (no clipping)."""
        self._check()
        A = _matrix("X", X, ncols=self.min_.size)
        return (A - self.min_) / (self.max_ - self.min_)

    def inverse_transform(self, Z: np.ndarray) -> np.ndarray:
        """``min + Z (max - min)``, shape ``(n, d)``, back in the data's units."""
        self._check()
        A = _matrix("Z", Z, ncols=self.min_.size)
        return self.min_ + A * (self.max_ - self.min_)

    def fit_transform(self, X: np.ndarray) -> np.ndarray:
        return self.fit(X).transform(X)

    def _set(self, lo: np.ndarray, hi: np.ndarray) -> None:
        if lo.ndim != 1 or lo.shape != hi.shape or not np.all(np.isfinite(lo) & np.isfinite(hi)):
            raise DataError(
                f"bounds must be finite vectors of one shape; got {lo.shape} and {hi.shape}"
            )
        bad = np.flatnonzero(hi <= lo)
        if bad.size:
            q = int(bad[0])
            raise DataError(
                f"column {q} has no extent (min = {lo[q]!r}, max = {hi[q]!r}): "
                "a constant column cannot be normalized"
            )
        self.min_, self.max_ = lo.copy(), hi.copy()

    def _check(self) -> None:
        if not hasattr(self, "min_"):
            raise NotFittedError("Normalizer is not fitted yet: call fit(X) first")


# --- the model as functions of arrays ---------------------------------------------------------


def premises_from_clusters(
    centers: np.ndarray, sigmas: np.ndarray, n_inputs: int
) -> tuple[np.ndarray, np.ndarray]:
    """Premise centres ``a`` and widths ``b = sqrt(2) sigma`` from subtractive clustering.

    Parameters
    ----------
    centers : ndarray of shape (k, n_inputs) or (k, n_inputs + n_outputs)
        Cluster centres (normalized units); the premises use the input part.
    sigmas : ndarray of shape (D,) or (k, D)
        ``subclust`` widths for ``exp(-(x - c)^2 / (2 sigma^2))``, ``D = centers.shape[1]``.
    n_inputs : int

    Returns
    -------
    a, b : ndarray of shape (k, n_inputs)
    """
    C = _matrix("centers", centers)
    k, D = C.shape
    if D < n_inputs:
        raise DataError(
            f"centers has {D} columns; expected at least the {n_inputs} inputs "
            "(input part first, as clustered on [inputs, outputs])"
        )
    S = np.asarray(sigmas, dtype=np.float64)
    if S.shape == (D,):
        S = np.broadcast_to(S, (k, D))
    if S.shape != (k, D):
        raise DataError(f"sigmas has shape {S.shape}; expected ({D},) or ({k}, {D})")
    if not np.all(np.isfinite(S) & (S > 0.0)):
        raise DataError("sigmas must be finite and > 0")
    return C[:, :n_inputs].copy(), math.sqrt(2.0) * S[:, :n_inputs].copy()


def layer_outputs(
    X: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    consequents: np.ndarray,
    kind: str = "tsukamoto",
    eps: float = DEFAULT_EPS,
) -> dict[str, np.ndarray]:
    """Every layer's output (numpy), for inspection and tests.

    Parameters
    ----------
    X : ndarray of shape (n, d)
        Normalized inputs.
    a, b : ndarray of shape (k, d)
        Premise centres and widths.
    consequents : ndarray of shape (n_features, m)
        Tsukamoto: rows ``[p_1 .. p_k, s_1 .. s_k]`` (``n_features = 2k``); Sugeno: rule-major
        ``[c_10, c_11 .. c_1d, c_20, ...]`` (``n_features = k (d + 1)``).

    Returns
    -------
    dict
        ``mu`` (n, k, d), ``log_w``, ``w``, ``wbar``, ``logit`` (n, k; the clipped
        ``ln(w / (1 - w))``, Tsukamoto only), ``z`` (n, k, m) and ``o`` (n, m).
    """
    X, a, b, C = _check_model_arrays(X, a, b, consequents, kind)
    k = a.shape[0]
    u = (X[:, None, :] - a) / b
    log_w = -np.sum(u * u, axis=2)
    wbar = _softmax(log_w)
    out = {"mu": np.exp(-u * u), "log_w": log_w, "w": np.exp(log_w), "wbar": wbar}
    if kind == "tsukamoto":
        g = _logit_np(log_w, eps)
        z = C[:k][None] + C[k:][None] * g[:, :, None]
        out["logit"] = g
    else:
        coef = C.reshape(k, X.shape[1] + 1, -1)
        z = coef[None, :, 0, :] + np.einsum("ni,kim->nkm", X, coef[:, 1:, :])
    out["z"] = z
    out["o"] = np.einsum("nk,nkm->nm", wbar, z)
    return out


def solve_consequents(
    X: np.ndarray,
    Y: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    kind: str = "tsukamoto",
    ridge: float = 0.0,
    eps: float = DEFAULT_EPS,
) -> np.ndarray:
    """Least-squares consequents for fixed premises (the "LSE" half of the hybrid rule).

    Minimizes ``|Phi C - Y|^2 + ridge |C|^2`` (Householder QR; the SVD's minimum-norm
    solution where the features are rank deficient). Shapes: ``X`` (n, d), ``Y`` (n, m), ``a``, ``b`` (k, d); returns ``C``
    (n_features, m) in the layout of :func:`layer_outputs`.
    """
    X, a, b, _ = _check_model_arrays(X, a, b, None, kind)
    Yt = _matrix("Y", Y, nrows=X.shape[0])
    core = _Core(X, kind, eps)
    with torch_single_thread():
        return core.lstsq(_t(a), _t(b), _t(Yt), float(ridge)).numpy()


def premise_jacobian(
    X: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    consequents: np.ndarray,
    kind: str = "tsukamoto",
    eps: float = DEFAULT_EPS,
) -> np.ndarray:
    """Analytic Jacobian of the outputs with respect to the premises.

    Returns
    -------
    ndarray of shape (n m, 2 k d)
        Row ``i m + q`` is output ``q`` of sample ``i``; columns are ``a.ravel()`` then
        ``b.ravel()``.
    """
    X, a, b, C = _check_model_arrays(X, a, b, consequents, kind)
    with torch_single_thread():
        _, J = _Core(X, kind, eps).jacobian(_t(a), _t(b), _t(C))
    return J.numpy()


def varpro_jacobian(
    X: np.ndarray,
    Y: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    kind: str = "tsukamoto",
    ridge: float = 0.0,
    eps: float = DEFAULT_EPS,
) -> tuple[np.ndarray, np.ndarray]:
    """Residual and Kaufman Jacobian of the reduced problem (consequents eliminated).

    The residual is that of ``min_C |Phi C - Y|^2 + ridge |C|^2`` at the premises: rows
    ``i m + q`` for output ``q`` of sample ``i``, then (with ridge) ``sqrt(ridge) C`` in
    row-major order. ``J^T r`` is half the gradient of the reduced objective.

    Returns
    -------
    J : ndarray of shape (rows, 2 k d)
        Columns ``a.ravel()`` then ``b.ravel()``.
    r : ndarray of shape (rows,)
    """
    X, a, b, _ = _check_model_arrays(X, a, b, None, kind)
    Yt = _t(_matrix("Y", Y, nrows=X.shape[0]))
    with torch_single_thread():
        core = _Core(X, kind, eps)
        ta, tb = _t(a), _t(b)
        J, r = _projected_jacobian(
            core, Yt, ta, tb, core.solve(ta, tb, Yt, float(ridge)), float(ridge)
        )
    return J.numpy(), r.numpy()


@dataclass(frozen=True)
class LMResult:
    """Outcome of :func:`lm_premises`: premises, final sum of squares and per-step history."""

    a: np.ndarray
    b: np.ndarray
    sse: float
    n_iter: int
    damping: float
    converged: bool
    history: np.ndarray  # (n_iter + 1,) sum of squared residuals, the start first


def lm_premises(
    X: np.ndarray,
    Y: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    consequents: np.ndarray,
    kind: str = "tsukamoto",
    eps: float = DEFAULT_EPS,
    max_iter: int = 200,
    damping: float = 1e-2,
    ftol: float = 1e-15,
) -> LMResult:
    """Levenberg–Marquardt on the premises with the consequents held.

    Minimizes ``sum (o(X; a, b, C) - Y)^2`` over ``a``, ``b`` (shapes (k, d)); stops when a
    step cannot lower it (damping above 1e10) or lowers it by less than ``ftol`` relatively.
    """
    X, a, b, C = _check_model_arrays(X, a, b, consequents, kind)
    Yt = _t(_matrix("Y", Y, ncols=C.shape[1], nrows=X.shape[0]))
    with torch_single_thread():
        core = _Core(X, kind, eps)
        ta, tb, tc = _t(a), _t(b), _t(C)
        sse = core.sse(ta, tb, tc, Yt)
        hist = [sse]
        lam = float(damping)
        converged = False
        it = 0
        for it in range(1, max_iter + 1):
            ta, tb, new, lam, _, ok = _lm_step(core, Yt, ta, tb, tc, lam, sse)
            if not ok:
                converged, it = True, it - 1
                break
            hist.append(new)
            small = sse - new <= ftol * sse
            sse = new
            if small:
                converged = True
                break
    return LMResult(ta.numpy(), tb.numpy(), sse, it, lam, converged, np.asarray(hist))


def lm_varpro(
    X: np.ndarray,
    Y: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    kind: str = "tsukamoto",
    ridge: float = 0.0,
    eps: float = DEFAULT_EPS,
    max_iter: int = 200,
    damping: float = 1e-2,
    ftol: float = 1e-15,
) -> LMResult:
    """Levenberg–Marquardt on the premises of the reduced problem (variable projection).

    Minimizes ``min_C |o(X; a, b, C) - Y|^2 + ridge |C|^2`` over ``a``, ``b`` (shapes (k, d)),
    the consequents ``C`` eliminated by least squares; ``sse`` and ``history`` are that
    objective. Stops as :func:`lm_premises`.
    """
    X, a, b, _ = _check_model_arrays(X, a, b, None, kind)
    Yt = _t(_matrix("Y", Y, nrows=X.shape[0]))
    with torch_single_thread():
        core = _Core(X, kind, eps)
        ta, tb = _t(a), _t(b)
        sol = core.solve(ta, tb, Yt, float(ridge))
        hist = [sol.obj]
        lam = float(damping)
        converged = False
        it = 0
        for it in range(1, max_iter + 1):
            old = sol.obj
            ta, tb, sol, lam, _, ok = _vp_step(core, Yt, ta, tb, sol, lam, float(ridge))
            if not ok:
                converged, it = True, it - 1
                break
            hist.append(sol.obj)
            if old - sol.obj <= ftol * old:
                converged = True
                break
    return LMResult(ta.numpy(), tb.numpy(), sol.obj, it, lam, converged, np.asarray(hist))


# --- the estimator ----------------------------------------------------------------------------


class NeFuMOP:
    """The NeFuMOP neuro-fuzzy regressor (SPEC §7), scikit-learn style, normalized units.

    Parameters
    ----------
    consequent : {"tsukamoto", "sugeno"}
        Tsukamoto sigmoid consequents (the paper's) or first-order Sugeno (a baseline).
    epochs : int
        Hybrid epochs (one LSE + one LM step each); training stops earlier if no LM step can
        lower the training objective (a stationary point).
    ridge : float
        Tikhonov weight of the consequent least squares (>= 0), on the residual sum of
        squares (not its mean). The default 1e-4 is a safety net against rules that drift off
        the data with huge consequents (measured on the 200-trajectory data set: the largest
        consequent 440 -> 43, checking RMS no worse at the paper's settings).
    lm_damping : float
        Initial Levenberg–Marquardt damping (Marquardt scaling by ``diag(J^T J)``).
    premise_step : {"varpro", "alternating"}
        The LM step on the premises: on the reduced problem, consequents eliminated by least
        squares (variable projection, Kaufman's Jacobian), or with the epoch's consequents
        held.
    seed : int
        Recorded for the artifact metadata; training is deterministic (the premises start at
        the cluster centres and nothing is drawn at random).
    callback : callable, optional
        ``callback(epoch, train_rms, check_rms, damping)`` after each epoch (1-based epoch;
        ``check_rms`` is NaN without checking data).
    eps : float
        Clipping of the rule strengths before the Tsukamoto inversion.

    Attributes
    ----------
    a_, b_ : ndarray of shape (k, d)
        Premise centres and widths (normalized input units).
    p_, s_ : ndarray of shape (k, m)
        Tsukamoto consequents (``None`` for Sugeno).
    coef_ : ndarray of shape (k, d + 1, m)
        Sugeno consequents ``[c_j0, c_j1 .. c_jd]`` (``None`` for Tsukamoto).
    consequents_ : ndarray of shape (n_features, m)
        The consequents in the layout of :func:`layer_outputs`.
    n_rules_, n_inputs_, n_outputs_ : int
    history_ : ndarray of shape (n_epochs, 3)
        Per epoch: training RMS, checking RMS (NaN without checking data), LM damping of the
        step (normalized units; RMS over all outputs).
    best_epoch_ : int
        1-based epoch whose model was kept (lowest checking RMS; without checking data, the
        final epoch: no selection).
    n_epochs_ : int
        Epochs actually run.
    """

    def __init__(
        self,
        consequent: str = "tsukamoto",
        epochs: int = 50,
        ridge: float = 1e-4,
        lm_damping: float = 1e-2,
        premise_step: str = "varpro",
        seed: int = 0,
        callback: Callback | None = None,
        eps: float = DEFAULT_EPS,
    ) -> None:
        self.consequent = consequent
        self.epochs = epochs
        self.ridge = ridge
        self.lm_damping = lm_damping
        self.premise_step = premise_step
        self.seed = seed
        self.callback = callback
        self.eps = eps

    def fit(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        centers: np.ndarray,
        sigmas: np.ndarray,
        X_check: np.ndarray | None = None,
        Y_check: np.ndarray | None = None,
    ) -> Self:
        """Train on normalized data; returns ``self``.

        Parameters
        ----------
        X : ndarray of shape (n, d)
            Normalized training inputs.
        Y : ndarray of shape (n, m) or (n,)
            Normalized training outputs.
        centers : ndarray of shape (k, d) or (k, d + m)
            Cluster centres (normalized); the input part gives the premise centres.
        sigmas : ndarray of shape (centers.shape[1],) or (k, centers.shape[1])
            Cluster widths; the premise widths are ``sqrt(2) sigma``.
        X_check, Y_check : ndarray, optional
            Checking data (both or neither): they select the epoch, never alter training.
        """
        self._check_hyperparameters()
        Xa = _matrix("X", X)
        Ya = _outputs("Y", Y, Xa.shape[0])
        d = Xa.shape[1]
        m = Ya.shape[1]
        a0, b0 = premises_from_clusters(centers, sigmas, d)
        if (X_check is None) != (Y_check is None):
            raise DataError("give both X_check and Y_check, or neither")
        check: tuple[_Core, torch.Tensor] | None = None
        if X_check is not None and Y_check is not None:
            Xc = _matrix("X_check", X_check, ncols=d)
            Yc = _outputs("Y_check", Y_check, Xc.shape[0], ncols=m)
            check = (_Core(Xc, self.consequent, self.eps), _t(Yc))

        with torch_single_thread():
            history, best = self._train(
                _Core(Xa, self.consequent, self.eps), _t(Ya), _t(a0), _t(b0), check
            )
        if best is None:  # pragma: no cover - epochs >= 1 is checked
            raise ConfigError("epochs must be at least 1")
        _, self.best_epoch_, ba, bb, bc = best
        self.history_ = np.asarray(history, dtype=np.float64).reshape(-1, 3)
        self.n_epochs_ = len(history)
        self._set_params(ba.numpy(), bb.numpy(), bc.numpy())
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Outputs (normalized units), shape ``(n, m)``, of normalized inputs ``X`` (n, d)."""
        self._check_fitted()
        Xa = _matrix("X", X, ncols=self.n_inputs_)
        out = np.empty((Xa.shape[0], self.n_outputs_))
        for start in range(0, Xa.shape[0], _CHUNK):
            sl = slice(start, start + _CHUNK)
            out[sl] = _forward_np(
                Xa[sl], self.a_, self.b_, self.consequents_, self.consequent, self.eps
            )
        return out

    def layers(self, X: np.ndarray) -> dict[str, np.ndarray]:
        """Every layer's output for normalized inputs ``X`` (see :func:`layer_outputs`)."""
        self._check_fitted()
        return layer_outputs(X, self.a_, self.b_, self.consequents_, self.consequent, self.eps)

    def rms(self, X: np.ndarray, Y: np.ndarray) -> float:
        """RMS error over all outputs (normalized units) on ``X`` (n, d), ``Y`` (n, m)."""
        P = self.predict(X)
        Ya = _outputs("Y", Y, P.shape[0], ncols=self.n_outputs_)
        return float(np.sqrt(np.mean((P - Ya) ** 2)))

    # --- internals ---------------------------------------------------------------------------

    def _train(
        self,
        core: _Core,
        Yt: torch.Tensor,
        ta: torch.Tensor,
        tb: torch.Tensor,
        check: tuple[_Core, torch.Tensor] | None,
    ) -> tuple[list[tuple[float, float, float]], _Best | None]:
        n, m = Yt.shape
        lam = float(self.lm_damping)
        ridge = float(self.ridge)
        history: list[tuple[float, float, float]] = []
        best: _Best | None = None
        sol = core.solve(ta, tb, Yt, ridge)
        for epoch in range(1, int(self.epochs) + 1):
            if self.premise_step == "varpro":
                # the LSE of the current premises is sol; the step re-solves its trials
                ta, tb, sol, lam, lam_used, ok = _vp_step(core, Yt, ta, tb, sol, lam, ridge)
                tc, sse = sol.C, sol.sse
            else:
                tc = sol.C
                ta, tb, sse, lam, lam_used, ok = _lm_step(
                    core, Yt, ta, tb, tc, lam, sol.sse, sol.terms
                )
            train_rms = math.sqrt(sse / (n * m))
            check_rms = math.nan
            if check is not None:
                check_rms = math.sqrt(check[0].sse(ta, tb, tc, check[1]) / check[1].numel())
            history.append((train_rms, check_rms, lam_used))
            if self.callback is not None:
                self.callback(epoch, train_rms, check_rms, lam_used)
            # without checking data nothing is selected: every epoch replaces the last
            score = check_rms if check is not None else -float(epoch)
            if best is None or score < best[0] or (math.isnan(best[0]) and not math.isnan(score)):
                best = (score, epoch, ta.clone(), tb.clone(), tc.clone())
            if not ok:
                break
            if self.premise_step != "varpro":
                sol = core.solve(ta, tb, Yt, ridge)

        return history, best

    def _set_params(self, a: np.ndarray, b: np.ndarray, C: np.ndarray) -> None:
        k, d = a.shape
        self.a_, self.b_, self.consequents_ = a, b, C
        self.n_rules_, self.n_inputs_, self.n_outputs_ = k, d, C.shape[1]
        self.p_: np.ndarray | None = None
        self.s_: np.ndarray | None = None
        self.coef_: np.ndarray | None = None
        if self.consequent == "tsukamoto":
            self.p_, self.s_ = C[:k].copy(), C[k:].copy()
        else:
            self.coef_ = C.reshape(k, d + 1, -1).copy()

    def _check_fitted(self) -> None:
        if not hasattr(self, "a_"):
            raise NotFittedError("NeFuMOP is not fitted yet: call fit(X, Y, centers, sigmas)")

    def _check_hyperparameters(self) -> None:
        if self.consequent not in KINDS:
            raise ConfigError(
                f"consequent = {self.consequent!r} is not allowed; allowed: {', '.join(KINDS)}"
            )
        if isinstance(self.epochs, bool) or not isinstance(self.epochs, int) or self.epochs < 1:
            raise ConfigError(f"epochs = {self.epochs!r} must be an integer >= 1")
        if not (math.isfinite(self.ridge) and self.ridge >= 0.0):
            raise ConfigError(f"ridge = {self.ridge} is not allowed: it must be >= 0")
        if self.premise_step not in PREMISE_STEPS:
            raise ConfigError(
                f"premise_step = {self.premise_step!r} is not allowed; allowed: "
                f"{', '.join(PREMISE_STEPS)}"
            )
        if not (math.isfinite(self.lm_damping) and self.lm_damping > 0.0):
            raise ConfigError(f"lm_damping = {self.lm_damping} is not allowed: it must be > 0")
        if not 0.0 < self.eps < 0.5:
            raise ConfigError(f"eps = {self.eps} is not allowed: it must lie in (0, 0.5)")


def fit_nefumop(
    X_train: np.ndarray,
    Y_train: np.ndarray,
    X_check: np.ndarray | None,
    Y_check: np.ndarray | None,
    centers: np.ndarray,
    sigmas: np.ndarray,
    config: TrainConfig,
    callback: Callback | None = None,
) -> NeFuMOP:
    """Train a :class:`NeFuMOP` with the settings of ``config`` on normalized data.

    ``centers`` and ``sigmas`` come from subtractive clustering of the normalized joint
    ``[inputs, outputs]`` training data; ``X_check``/``Y_check`` may be ``None``.
    """
    config.validate()
    model = NeFuMOP(
        consequent=config.consequent,
        epochs=config.epochs,
        ridge=config.ridge,
        lm_damping=config.lm_damping,
        premise_step=config.premise_step,
        seed=config.seed,
        callback=callback,
    )
    return model.fit(X_train, Y_train, centers, sigmas, X_check, Y_check)


# --- torch core (training) --------------------------------------------------------------------


class _Core:
    """The model's terms and analytic Jacobian on one fixed input matrix (torch, float64)."""

    def __init__(self, X: np.ndarray, kind: str, eps: float) -> None:
        self.X = _t(X)
        self.Xt = self.X.T.contiguous()  # (d, n): samples last, the long axis of the terms
        self.kind = kind
        self._jt = torch.empty(0, dtype=torch.float64)  # jacobian_t's reused buffer
        self.log_lo = math.log(eps)
        self.log_hi = math.log1p(-eps)
        if kind == "sugeno":
            self.X1 = torch.cat([torch.ones_like(self.X[:, :1]), self.X], dim=1)

    def terms(self, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """``ut`` (k, d, n), the scaled distances ``(x_i - a_ji) / b_ji`` (samples last), then
        ``wbar`` (n, k), clipped logit ``g`` and its slope ``g'`` (n, k), the last three
        transposed views of (k, n) tensors: computed with the samples last too."""
        # in place, no (k, d, n) temporaries: each fresh one costs page faults (measured)
        ut = (self.Xt - a[:, :, None]).div_(b[:, :, None])
        log_w = torch.zeros(ut.shape[::2], dtype=ut.dtype)  # (k, n)
        for i in range(ut.shape[1]):
            log_w.addcmul_(ut[:, i], ut[:, i], value=-1.0)
        wbar = torch.softmax(log_w, dim=0)
        if self.kind != "tsukamoto":
            return ut, wbar.T, wbar.T, wbar.T
        lc = log_w.clamp(self.log_lo, self.log_hi)
        one_minus_w = -torch.expm1(lc)
        g = lc - torch.log(one_minus_w)
        inside = (log_w > self.log_lo) & (log_w < self.log_hi)
        gp = torch.where(inside, 1.0 / one_minus_w, torch.zeros_like(lc))
        return ut, wbar.T, g.T, gp.T

    def features(self, wbar: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        if self.kind == "tsukamoto":
            return torch.cat([wbar, wbar * g], dim=1)
        n = wbar.shape[0]
        return (wbar[:, :, None] * self.X1[:, None, :]).reshape(n, -1)

    def outputs(self, a: torch.Tensor, b: torch.Tensor, C: torch.Tensor) -> torch.Tensor:
        _, wbar, g, _ = self.terms(a, b)
        return self.features(wbar, g) @ C

    def sse(self, a: torch.Tensor, b: torch.Tensor, C: torch.Tensor, Y: torch.Tensor) -> float:
        r = self.outputs(a, b, C) - Y
        return float((r * r).sum())

    def lstsq(
        self, a: torch.Tensor, b: torch.Tensor, Y: torch.Tensor, ridge: float
    ) -> torch.Tensor:
        return self.solve(a, b, Y, ridge).C

    def solve(self, a: torch.Tensor, b: torch.Tensor, Y: torch.Tensor, ridge: float) -> _Solved:
        """Least-squares consequents for the premises ``a``, ``b``, and what VarPro needs."""
        terms = self.terms(a, b)
        _, wbar, g, _ = terms
        Phi = self.features(wbar, g)
        n, p = Phi.shape
        A, rhs = Phi, Y
        if ridge > 0.0:
            A = torch.cat([Phi, math.sqrt(ridge) * torch.eye(p, dtype=Phi.dtype)], dim=0)
            rhs = torch.cat([Y, torch.zeros((p, Y.shape[1]), dtype=Y.dtype)], dim=0)
        # Householder QR: deterministic (MKL's gelsy is not: its rounding depends on memory
        # alignment, measured). A nearly singular R (ridge = 0 and collinear features) falls
        # back to the SVD's minimum-norm solution. Either way Q is an orthonormal basis of the
        # range of the (augmented) features, which variable projection projects off.
        Q, R = torch.linalg.qr(A)
        diag = torch.diagonal(R).abs()
        if float(diag.min()) > 1e-10 * float(diag.max()):
            C = torch.linalg.solve_triangular(R, Q.T @ rhs, upper=True)
        else:
            U, sv, Vh = torch.linalg.svd(A, full_matrices=False)
            keep = sv > float(sv[0]) * max(A.shape) * np.finfo(np.float64).eps
            Q = U[:, keep]
            C = Vh[keep].T @ ((Q.T @ rhs) / sv[keep, None])
        r = Phi @ C - Y
        sse = float((r * r).sum())
        obj = sse + ridge * float((C * C).sum()) if ridge > 0.0 else sse
        return _Solved(C, Q[:n], Q[n:], sse, obj, terms, r)

    def jacobian(
        self,
        a: torch.Tensor,
        b: torch.Tensor,
        C: torch.Tensor,
        terms: tuple[torch.Tensor, ...] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Outputs ``O`` (n, m) and ``dO/d[a, b]`` (n m, 2 k d); ``terms`` are those of
        :meth:`terms` at ``a``, ``b`` if already at hand."""
        O, Jt = self.jacobian_t(a, b, C, terms)
        P, m, n = Jt.shape
        return O, Jt.permute(2, 1, 0).reshape(n * m, P)

    def jacobian_t(
        self,
        a: torch.Tensor,
        b: torch.Tensor,
        C: torch.Tensor,
        terms: tuple[torch.Tensor, ...] | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Outputs ``O`` (n, m) and the transposed Jacobian ``Jt`` (2 k d, m, n),
        ``Jt[c, q, i] = dO[i, q] / d theta_c`` with ``theta = [a.ravel(), b.ravel()]``.

        The premises of rule ``j`` act on the outputs only through ``log w_j``, so ``Jt`` is
        the product of ``dO_q / d log w_j`` (k, m, n) and ``d log w_j / d[a_j, b_j]``
        (2, k, d, n); samples last, every broadcast runs along the long axis. ``Jt`` is a view
        of a buffer of the core, overwritten by the next call: a fresh one per call (tens of
        MB) costs more in page faults than the product itself (measured).
        """
        ut, wbar, g, gp = self.terms(a, b) if terms is None else terms
        O = self.features(wbar, g) @ C
        k, d, n = ut.shape
        wt, Ot = wbar.T, O.T.contiguous()  # (k, n), (m, n)
        if self.kind == "tsukamoto":
            Cc = C.contiguous()  # the LSE's are column-major: keep every product row-major
            p, s = Cc[:k, :, None], Cc[k:, :, None]  # (k, m, 1)
            z = p + s * g.T[:, None, :]  # (k, m, n)
            D = wt[:, None, :] * (z - Ot[None]) + (wt * gp.T)[:, None, :] * s
        else:
            coef = C.reshape(k, d + 1, -1)
            z = coef.transpose(1, 2) @ self.X1.T  # (k, m, n)
            D = wt[:, None, :] * (z - Ot[None])
        dl_da = (2.0 * ut).div_(b[:, :, None])  # d log w_j / d a_ji, (k, d, n)
        shape = (2, k, d, D.shape[1], n)
        if self._jt.shape != shape:
            self._jt = torch.empty(shape, dtype=torch.float64)
        Jt = self._jt
        torch.mul(dl_da[:, :, None], D[:, None], out=Jt[0])
        torch.mul(Jt[0], ut[:, :, None], out=Jt[1])  # d log w_j / d b_ji = u_ji d / d a_ji
        return O, Jt.reshape(2 * k * d, -1, n)


@dataclass(frozen=True)
class _Solved:
    """Consequents ``C`` of the LSE, the basis ``[Q_top; Q_bot]`` of the range of the augmented
    features ``[Phi; sqrt(ridge) I]`` (``Q_bot`` has no rows without ridge), the residual sum
    of squares, the objective (``sse + ridge |C|^2``), the premises' :meth:`_Core.terms`
    and the residual ``Phi C - Y``."""

    C: torch.Tensor
    Q_top: torch.Tensor
    Q_bot: torch.Tensor
    sse: float
    obj: float
    terms: tuple[torch.Tensor, ...]  # _Core.terms of the premises
    residual: torch.Tensor  # Phi C - Y, (n, m)


def _projected_jacobian(
    core: _Core, Y: torch.Tensor, a: torch.Tensor, b: torch.Tensor, sol: _Solved, ridge: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Kaufman's variable-projection Jacobian and residual of the reduced problem.

    The residual of ``min_C |Phi C - Y|^2 + ridge |C|^2`` is ``r = P_perp [Y; 0]`` with
    ``P_perp`` the projector off the range of ``[Phi; sqrt(ridge) I]``; Kaufman's Jacobian
    drops the term of its derivative that is orthogonal to ``r``:
    ``J_K = P_perp [dPhi/dtheta C; 0]``, per output column. Its gradient ``J_K^T r`` is the
    reduced objective's exact one. Returns ``J_K`` ((n + p) m or n m rows, 2 k d columns,
    rows in output-major order per block) and ``r`` alike.
    """
    n, m = Y.shape
    O, J = core.jacobian(a, b, sol.C)
    P = J.shape[1]
    J3 = J.reshape(n, m, P)
    T = torch.einsum("np,nmc->pmc", sol.Q_top, J3)  # Q_top^T J_q for every output q
    J_top = (J3 - torch.einsum("np,pmc->nmc", sol.Q_top, T)).reshape(n * m, P)
    r_top = (O - Y).reshape(-1)
    if sol.Q_bot.shape[0] == 0:
        return J_top, r_top
    J_bot = -torch.einsum("np,pmc->nmc", sol.Q_bot, T).reshape(-1, P)
    r_bot = math.sqrt(ridge) * sol.C.reshape(-1)
    return torch.cat([J_top, J_bot]), torch.cat([r_top, r_bot])


def _gauss_newton(
    Jt: torch.Tensor, R: torch.Tensor, Q_top: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss–Newton matrix and gradient of a premise step, without forming Kaufman's Jacobian.

    ``Jt`` (P, m, n) is the held-consequents Jacobian of :meth:`_Core.jacobian_t` (``J_q``:
    its ``(n, P)`` block of output ``q``, transposed) and ``R`` (n, m) the residual
    ``O - Y``. Without ``Q_top`` this returns ``J^T J`` and ``J^T R`` of the stacked ``J_q``.
    With ``Q_top`` (n, p'), the top block of the orthonormal basis ``Q`` of the augmented
    features (:class:`_Solved`), it returns them for Kaufman's ``J_K = P_perp [J_q; 0]`` and
    the reduced residual ``r = [R; sqrt(ridge) C]`` of :func:`_projected_jacobian`: as
    ``P_perp`` is an orthogonal projector and ``Q^T Q = I``,
    ``J_K^T J_K = sum_q (J_q^T J_q - T_q^T T_q)`` with ``T_q = Q_top^T J_q``; and as ``r``
    (a least-squares residual) lies in its range, ``J_K^T r = sum_q J_q^T R_q``: the ridge
    rows never enter.

    Returns ``A`` (P, P), exactly symmetric, and ``grad`` (P,).
    """
    P, m, n = Jt.shape
    M = Jt.reshape(P, m * n)
    A = _gram(M)
    if Q_top is not None:
        T = Jt.reshape(P * m, n) @ Q_top  # rows (c, q): the T_q^T side by side
        A -= _gram(T.reshape(P, -1))
    return A, M @ R.T.reshape(-1)


def _gram(M: torch.Tensor, blocks: int = 6) -> torch.Tensor:
    """``M M^T`` for ``M`` of shape (P, N), exactly symmetric: the upper triangle of
    ``blocks`` row blocks is computed (7/12 of the products for 6 blocks) and mirrored."""
    P = M.shape[0]
    A = torch.empty((P, P), dtype=M.dtype)
    edges = [round(i * P / blocks) for i in range(blocks + 1)]
    for lo, hi in itertools.pairwise(edges):
        A[lo:hi, lo:] = M[lo:hi] @ M[lo:].T
    U = torch.triu(A)
    return U + torch.triu(U, 1).T


def _vp_step(
    core: _Core,
    Y: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    sol: _Solved,
    lam: float,
    ridge: float,
) -> tuple[torch.Tensor, torch.Tensor, _Solved, float, float, bool]:
    """One accepted variable-projection LM step on the premises (damping raised until the
    reduced objective falls; each trial re-solves its consequents).

    Returns the premises, their LSE solution, the damping for the next step, the damping of
    this step and whether a step was accepted (if not, everything is unchanged).
    """
    _, Jt = core.jacobian_t(a, b, sol.C, sol.terms)
    A, grad = _gauss_newton(Jt, sol.residual, sol.Q_top)

    def trial(a1: torch.Tensor, b1: torch.Tensor) -> tuple[float, _Solved]:
        new = core.solve(a1, b1, Y, ridge)
        return new.obj, new

    a1, b1, new, lam_next, lam_used, ok = _damped_search(A, grad, a, b, lam, sol.obj, trial)
    return a1, b1, new if new is not None else sol, lam_next, lam_used, ok


def _lm_step(
    core: _Core,
    Y: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    C: torch.Tensor,
    lam: float,
    sse0: float,
    terms: tuple[torch.Tensor, ...] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, float, float, float, bool]:
    """One accepted LM step (damping raised until the error falls); ``terms`` are
    :meth:`_Core.terms` at ``a``, ``b`` if already at hand.

    Returns the premises, their sum of squares, the damping for the next step, the damping
    of this step and whether a step was accepted (if not, the premises are unchanged).
    """
    O, Jt = core.jacobian_t(a, b, C, terms)
    A, grad = _gauss_newton(Jt, O - Y)

    def trial(a1: torch.Tensor, b1: torch.Tensor) -> tuple[float, float]:
        sse = core.sse(a1, b1, C, Y)
        return sse, sse

    a1, b1, sse, lam_next, lam_used, ok = _damped_search(A, grad, a, b, lam, sse0, trial)
    return a1, b1, sse if sse is not None else sse0, lam_next, lam_used, ok


_T = TypeVar("_T")


def _damped_search(
    A: torch.Tensor,
    grad: torch.Tensor,
    a: torch.Tensor,
    b: torch.Tensor,
    lam: float,
    current: float,
    trial: Callable[[torch.Tensor, torch.Tensor], tuple[float, _T]],
) -> tuple[torch.Tensor, torch.Tensor, _T | None, float, float, bool]:
    """Marquardt's damped Gauss–Newton step on the premises ``(a, b)`` with Gauss–Newton
    matrix ``A = J^T J`` and gradient ``grad = J^T r`` (:func:`_gauss_newton`): the damping
    is raised (x10) until ``trial(a1, b1)`` returns an objective below ``current`` with
    every width above ``_B_MIN``.

    Returns the premises, what ``trial`` returned with them (``None`` if no step was
    accepted), the damping for the next step, the damping of this one and whether a step
    was accepted (if not, the premises are unchanged).
    """
    scale = _damping_scale(A)
    theta = torch.cat([a.reshape(-1), b.reshape(-1)])
    half = a.numel()
    while True:
        L, info = torch.linalg.cholesky_ex(A + torch.diag(lam * scale))
        if int(info) == 0:
            t = theta - torch.cholesky_solve(grad[:, None], L)[:, 0]
            a1, b1 = t[:half].reshape(a.shape), t[half:].reshape(b.shape)
            if float(b1.min()) > _B_MIN:
                value, out = trial(a1, b1)
                if math.isfinite(value) and value < current:
                    return a1, b1, out, max(lam * _LAM_DEC, _LAM_MIN), lam, True
        if lam * _LAM_INC > _LAM_MAX:
            return a, b, None, lam, lam, False
        lam *= _LAM_INC


def _damping_scale(A: torch.Tensor) -> torch.Tensor:
    """Marquardt's damping scale: ``diag(A)``, floored at ``_SCALE_REL`` of its maximum."""
    dg = torch.diagonal(A)
    return dg.clamp_min(max(float(dg.max()) * _SCALE_REL, 1e-300))


# --- numpy helpers ----------------------------------------------------------------------------


def _forward_np(
    X: np.ndarray, a: np.ndarray, b: np.ndarray, C: np.ndarray, kind: str, eps: float
) -> np.ndarray:
    k = a.shape[0]
    u = (X[:, None, :] - a) / b
    log_w = -np.einsum("nkd,nkd->nk", u, u)
    wbar = _softmax(log_w)
    if kind == "tsukamoto":
        g = _logit_np(log_w, eps)
        return np.asarray(wbar @ C[:k] + (wbar * g) @ C[k:])
    n = X.shape[0]
    X1 = np.concatenate([np.ones((n, 1)), X], axis=1)
    return np.asarray((wbar[:, :, None] * X1[:, None, :]).reshape(n, -1) @ C)


def _softmax(log_w: np.ndarray) -> np.ndarray:
    e = np.exp(log_w - log_w.max(axis=1, keepdims=True))
    return np.asarray(e / e.sum(axis=1, keepdims=True))


def _logit_np(log_w: np.ndarray, eps: float) -> np.ndarray:
    lc = np.clip(log_w, math.log(eps), math.log1p(-eps))
    return np.asarray(lc - np.log(-np.expm1(lc)))


def _t(A: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(A, dtype=np.float64))


def _outputs(name: str, Y: Any, n: int, ncols: int | None = None) -> np.ndarray:
    Ya = np.asarray(Y, dtype=np.float64)
    if Ya.ndim == 1:
        Ya = Ya[:, None]
    return _matrix(name, Ya, ncols=ncols, nrows=n)


def _check_model_arrays(
    X: Any, a: Any, b: Any, C: Any, kind: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    if kind not in KINDS:
        raise ConfigError(f"kind = {kind!r} is not allowed; allowed: {', '.join(KINDS)}")
    Xa = _matrix("X", X)
    d = Xa.shape[1]
    aa = _matrix("a", a, ncols=d)
    ba = _matrix("b", b, ncols=d)
    if ba.shape != aa.shape:
        raise DataError(f"b has shape {ba.shape}; a has {aa.shape}")
    if not np.all(ba > 0.0):
        raise DataError("premise widths b must be > 0")
    k = aa.shape[0]
    if C is None:
        return Xa, aa, ba, np.empty((0, 0))
    n_feat = 2 * k if kind == "tsukamoto" else k * (d + 1)
    Ca = _matrix("consequents", C)
    if Ca.shape[0] != n_feat:
        raise DataError(
            f"consequents has {Ca.shape[0]} rows; a {kind} model of {k} rules on {d} inputs "
            f"needs {n_feat}"
        )
    return Xa, aa, ba, Ca
