"""Subtractive clustering (Chiu 1994) with the exact semantics of MATLAB ``subclust``.

The data are mapped into the unit hyperbox (by their own bounds, or by given ones, with
clipping to ``[0, 1]``). Every point gets a potential ``P_i = sum_j exp(-alpha d_ij^2)``,
``alpha = 4 / r_a^2`` (per dimension where the radius is a vector). The point of highest
potential ``P1`` is the first centre; after each acceptance of a centre ``c`` of potential
``P_c`` every potential loses ``P_c exp(-beta d^2)``, ``beta = 4 / (squash r_a)^2`` (clipped at
zero), and the point of highest remaining potential ``P`` is examined:

- ``P > accept P1``: accepted;
- ``P <= reject P1``: rejected, and the search stops;
- otherwise (gray zone): accepted if ``d_min / r_a + P / P1 >= 1`` (``d_min`` the distance to
  the nearest centre, measured in radii), else its potential is set to 0 and the next highest
  is examined.

The potentials are accumulated over cache-sized tiles of pairs, each pair evaluated once, so
memory is ``O(n d)`` plus one tile of ``max(block_size^2, 2^18)`` doubles (2 MiB at the
configured 256 rows), not ``O(n^2)``; the squared distances come from a matrix product, which
holds the potentials to a relative ``~1e-15 max_i |z_i - mean|^2`` (see :func:`potentials`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Self

import numpy as np

from pkmpipe.config import ClusterConfig
from pkmpipe.exceptions import ConfigError, DataError, NotFittedError

__all__ = ["SubtractiveClustering", "potentials"]

#: Entries (doubles) of one tile of pairs: 2 MiB, about a core's L2 cache.
_TILE = 2**18


class SubtractiveClustering:
    """Subtractive clustering estimator (scikit-learn style, MATLAB ``subclust`` semantics).

    Parameters
    ----------
    radius : float or sequence of float
        Range of influence ``r_a`` of a centre, in units of the data range (unit hyperbox);
        a scalar for every dimension or one value per dimension.
    squash_factor : float
        Multiplies ``r_a`` to give the neighbourhood whose potential an accepted centre removes.
    accept_ratio, reject_ratio : float
        Fractions of the first centre's potential ``P1`` above which a point is accepted and at
        or below which the search stops; in between is the gray zone.
    block_size : int
        Rows per block when accumulating potentials (memory ``O(n d + block_size^2)``, see
        :func:`potentials`).
    bounds : array_like of shape (2, d), optional
        Minimum (row 0) and maximum (row 1) of each dimension used to map the data into the
        unit hyperbox; the data's own bounds if ``None``.

    Attributes
    ----------
    centers_ : ndarray of shape (k, d)
        Cluster centres in the data's units (data points, after the clipping to the bounds).
    sigmas_ : ndarray of shape (d,)
        Shared Gaussian widths ``r_a (max - min) / sqrt(8)``, for ``exp(-(x - c)^2 / (2 s^2))``.
    n_clusters_ : int
        Number of centres ``k``.
    bounds_ : ndarray of shape (2, d)
        Bounds used for the normalization.
    potentials_ : ndarray of shape (k,)
        Potential of each centre when it was accepted; ``potentials_[0]`` is ``P1``.
    center_indices_ : ndarray of shape (k,)
        Row of ``X`` that became each centre.
    """

    def __init__(
        self,
        radius: float | Sequence[float] = 0.9,
        squash_factor: float = 0.5,
        accept_ratio: float = 1.0,
        reject_ratio: float = 0.7,
        block_size: int = 2048,
        bounds: np.ndarray | Sequence[Sequence[float]] | None = None,
    ) -> None:
        self.radius = radius
        self.squash_factor = squash_factor
        self.accept_ratio = accept_ratio
        self.reject_ratio = reject_ratio
        self.block_size = block_size
        self.bounds = bounds

    @classmethod
    def from_config(
        cls,
        config: ClusterConfig,
        bounds: np.ndarray | Sequence[Sequence[float]] | None = None,
    ) -> SubtractiveClustering:
        """An unfitted estimator with the parameters of a :class:`ClusterConfig`."""
        return cls(
            radius=config.radius,
            squash_factor=config.squash_factor,
            accept_ratio=config.accept_ratio,
            reject_ratio=config.reject_ratio,
            block_size=config.block_size,
            bounds=bounds,
        )

    def fit(self, X: np.ndarray) -> Self:
        """Find the cluster centres of ``X`` (shape ``(n, d)``, any units); returns ``self``."""
        X = _as_data(X)
        d = X.shape[1]
        radii = self._radii(d)
        self._check_parameters()
        lo, hi = self._bounds(X)
        span = hi - lo
        Xn = np.clip((X - lo) / span, 0.0, 1.0)

        pot = potentials(Xn / radii, block_size=int(self.block_size))
        p1 = float(pot.max())
        sq = Xn / (self.squash_factor * radii)
        za = Xn / radii

        chosen: list[int] = []
        chosen_pot: list[float] = []
        while True:
            idx = int(np.argmax(pot))  # first maximum, as MATLAB's max
            pc = float(pot[idx])
            if pc <= 0.0:
                break
            ratio = pc / p1
            # The first centre is always accepted (Chiu; MATLAB does so too, except for
            # reject_ratio = 1, where it would return no centre at all).
            if chosen and not ratio > self.accept_ratio:
                if not ratio > self.reject_ratio:
                    break
                dmin = math.sqrt(float(np.min(np.sum((za[chosen] - za[idx]) ** 2, axis=1))))
                if ratio + dmin < 1.0:
                    pot[idx] = 0.0
                    continue
            chosen.append(idx)
            chosen_pot.append(pc)
            pot -= pc * np.exp(-4.0 * np.sum((sq - sq[idx]) ** 2, axis=1))
            np.maximum(pot, 0.0, out=pot)

        index = np.asarray(chosen, dtype=np.intp)
        self.center_indices_ = index
        self.centers_ = Xn[index] * span + lo
        self.sigmas_ = radii * span / math.sqrt(8.0)
        self.n_clusters_ = len(chosen)
        self.bounds_ = np.stack([lo, hi])
        self.potentials_ = np.asarray(chosen_pot, dtype=np.float64)
        return self

    def fit_predict(self, X: np.ndarray) -> np.ndarray:
        """Fit, then the index of the nearest centre (in radii) of each row, shape ``(n,)``."""
        return self.fit(X).predict(X)

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Index of the nearest centre of each row of ``X`` (shape ``(n, d)``), in radii units."""
        if not hasattr(self, "centers_"):
            raise NotFittedError("SubtractiveClustering is not fitted yet: call fit(X) first")
        X = _as_data(X)
        if X.shape[1] != self.centers_.shape[1]:
            raise DataError(
                f"X has {X.shape[1]} columns; the clustering was fitted on {self.centers_.shape[1]}"
            )
        scale = 1.0 / (self._radii(X.shape[1]) * (self.bounds_[1] - self.bounds_[0]))
        Z, C = X * scale, self.centers_ * scale
        d2 = np.zeros((X.shape[0], C.shape[0]))
        for q in range(X.shape[1]):
            d2 += np.subtract.outer(Z[:, q], C[:, q]) ** 2
        return np.argmin(d2, axis=1)

    # --- internals ---------------------------------------------------------------------------

    def _radii(self, d: int) -> np.ndarray:
        r = np.asarray(self.radius, dtype=np.float64)
        if r.ndim == 0:
            r = np.full(d, float(r))
        if r.shape != (d,):
            raise ConfigError(
                f"radius has {r.size} values; expected a scalar or {d} (one per data dimension)"
            )
        if not np.all(np.isfinite(r) & (r > 0.0)):
            raise ConfigError(f"radius = {r.tolist()} is not allowed: every radius must be > 0")
        return r

    def _check_parameters(self) -> None:
        s = float(self.squash_factor)
        if not (math.isfinite(s) and s > 0.0):
            raise ConfigError(f"squash_factor = {s} is not allowed: it must be > 0")
        for name in ("accept_ratio", "reject_ratio"):
            v = float(getattr(self, name))
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"{name} = {v} is not allowed: it must lie in [0, 1]")
        if self.reject_ratio > self.accept_ratio:
            raise ConfigError(
                f"reject_ratio = {self.reject_ratio} must not exceed "
                f"accept_ratio = {self.accept_ratio}"
            )
        if int(self.block_size) < 1:
            raise ConfigError(f"block_size = {self.block_size} must be at least 1")

    def _bounds(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = X.shape[1]
        if self.bounds is None:
            lo, hi = X.min(axis=0), X.max(axis=0)
        else:
            b = np.asarray(self.bounds, dtype=np.float64)
            if b.shape != (2, d) or not np.all(np.isfinite(b)):
                raise ConfigError(
                    f"bounds has shape {b.shape}; expected finite values of shape (2, {d}) "
                    "(row 0 the minima, row 1 the maxima)"
                )
            lo, hi = b[0].copy(), b[1].copy()
        flat = np.flatnonzero(hi <= lo)
        if flat.size:
            q = int(flat[0])
            raise DataError(
                f"data dimension {q} has no extent: max = {hi[q]!r} <= min = {lo[q]!r}; "
                "a constant column cannot be clustered (drop it or give bounds)"
            )
        return lo, hi


def potentials(Z: np.ndarray, block_size: int = 2048) -> np.ndarray:
    """Chiu potentials ``P_i = sum_j exp(-4 |z_i - z_j|^2)`` of scaled points.

    Each pair is evaluated once (the sum is symmetric): row block ``I`` (``block_size`` rows)
    against itself and every later column, in column tiles of about ``_TILE`` entries in all
    (cache-sized); a tile's row sums go to block ``I``, its column sums to the columns' rows.
    The squared distances of a tile come from one matrix product (torch, MKL, on
    ``torch.get_num_threads()`` threads) by ``|a - b|^2 = |a|^2 + |b|^2 - 2 a.b``, with the
    points centred on their mean and the result clipped at 0, then one ``exp`` pass.

    Precision: the identity loses absolute, not relative, precision in ``d^2``, about
    ``eps (|a|^2 + |b|^2)`` (``eps = 2.2e-16``; ``a, b`` centred), so each term
    ``exp(-4 d^2)``, and so each potential (a sum of positive terms), carries a relative error
    of order ``eps M``, ``M = max_i |z_i - mean(z)|^2`` (measured at most ``5 eps M``; the
    tests hold it to ``16 eps M``), on top of the rounding of the sums (the tiles' partial sums
    are added in turn: a few ``eps``). Self terms are exactly 1. For points in the unit
    hyperbox divided by a radius ``r``, ``M <= d / r^2``. Measured against the direct
    ``sum_q (z_iq - z_jq)^2`` (MATLAB's, and this function's before): ``1e-15`` on the joint
    training data (3200 x 7, ``r = 0.9``), ``3.2e-15`` on 200 000 rows resampled from it with
    2 % jitter (``M = 1.3``), ``2.4e-15`` for two tight groups in opposite corners of the box,
    ``1.6e-13`` for those at ``r = 0.1`` (``M = 176``).

    Parameters
    ----------
    Z : ndarray of shape (n, d)
        Points already divided by the radii (``alpha = 4`` in these units).
    block_size : int
        Rows per block; the tiles hold ``block_size x max(block_size, _TILE / block_size)``
        doubles, so memory is ``O(n d + max(block_size^2, _TILE))`` (2 MiB for up to 512
        rows). The block size decides which of ``(i, j)``, ``(j, i)`` is evaluated and the
        order of the sums: results for different block sizes agree within the precision
        above, not bit for bit. For a given input and block size they are bit-identical from
        run to run (also measured: across 1, 2 and 3 threads).

    Returns
    -------
    ndarray of shape (n,)
    """
    import torch  # here: `pkm cluster` and the estimator's import stay light

    Z = np.asarray(Z, dtype=np.float64)
    n = Z.shape[0]
    if n == 0:
        return np.zeros(0)
    Zc = Z - Z.mean(axis=0)
    sq = np.einsum("ij,ij->i", Zc, Zc)
    ones = np.ones((n, 1))
    # left_i . right_j = 8 z_i.z_j - 4 |z_i|^2 - 4 |z_j|^2 = -4 |z_i - z_j|^2 (up to rounding);
    # the factors 8 and -4 are powers of two, so they add no rounding.
    left = torch.from_numpy(np.hstack([8.0 * Zc, -4.0 * sq[:, None], -4.0 * ones]))
    right = torch.from_numpy(np.hstack([Zc, ones, sq[:, None]]))
    rows = max(1, min(int(block_size), n))
    width = max(rows, -(-_TILE // rows))
    # numpy-owned memory, so that tracemalloc (bench.fuzzy) sees it
    buf = torch.from_numpy(np.empty(rows * width))
    out = torch.from_numpy(np.zeros(n))
    for start in range(0, n, rows):
        stop = min(start + rows, n)
        a = left[start:stop]
        for c0 in range(start, n, width):
            c1 = min(c0 + width, n)
            t = buf[: (stop - start) * (c1 - c0)].view(stop - start, c1 - c0)
            torch.mm(a, right[c0:c1].T, out=t)
            if c0 == start:  # the diagonal block: exact self terms
                t[:, : stop - start].fill_diagonal_(0.0)
            t.clamp_(max=0.0)
            t.exp_()
            out[start:stop] += t.sum(dim=1)
            if c0 == start:  # columns of the block itself are its rows: counted above
                if c1 > stop:
                    out[stop:c1] += t[:, stop - start :].sum(dim=0)
            else:
                out[c0:c1] += t.sum(dim=0)
    return out.numpy()


def _as_data(X: np.ndarray) -> np.ndarray:
    try:
        A = np.asarray(X, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"X must be a numeric array of shape (n, d): {e}") from e
    if A.ndim != 2 or A.shape[0] < 1 or A.shape[1] < 1:
        raise DataError(f"X has shape {A.shape}; expected (n, d) with n >= 1 and d >= 1")
    if not np.all(np.isfinite(A)):
        raise DataError("X holds NaN or infinite values")
    return A
