"""How a learned proposal describes a whole move: the trajectory encoding and its reduced basis.

A rest-to-rest move of ``N`` periods from ``X_0`` to ``X_T`` (task dimension ``n``) is encoded
in its *move frame*: ``u = (X_T - X_0) / L`` along the move (``L = |X_T - X_0|``) and ``n - 1``
unit vectors across it (for ``n = 2`` the rotation of ``u`` by +90°; otherwise the columns of the
Householder reflection that maps the first axis onto ``u``). The features of a move are

    log(h_k / h_max)                              k = 0 … N-1      (N)
    (Ẋ_k · u) / v_max                             k = 1 … N-1      (N - 1)
    (Ẋ_k · e_j) / v_max, across axes e_j          k = 1 … N-1      ((N - 1)(n - 1))

(``Ẋ_0 = Ẋ_N = 0``): the periods and the velocity at every interior sample, which fix the
accelerations ``v_k = (Ẋ_{k+1} - Ẋ_k) / h_k`` of the exact step. Velocities rather than
accelerations, because a velocity profile keeps its shape (cruise at ``v_max``, rest at both
ends) across moves, and because stretching a period then changes only that period's
acceleration (:mod:`pkmpipe.online.repair`). Periods in log scale: they span two decades
(``h_min`` … ``h_max``), and the short ones at both ends, where the forces peak, need the
same relative accuracy as the long ones (measured on the default data set: median cost
ratio 1.00052 against 1.00062 in linear scale); decoded periods are positive by construction.

:class:`TrajectoryBasis` is the principal-component basis of the standardized features of the
training moves, for the models that predict a few coefficients instead of every feature.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pkmpipe.exceptions import DataError

#: Name of this encoding, recorded with every saved proposal model (and checked on loading).
ENCODING = "log-periods, frame velocities / v_max"
#: Moves shorter than this (m) have no direction: the learned planner does not plan them.
MIN_LENGTH = 1e-9


def n_features(N: int, n: int) -> int:
    """Length of the encoding of a move of ``N`` periods in ``n`` task coordinates."""
    return N + (N - 1) * n


def move_frame(starts: np.ndarray, goals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Length ``L`` ``(B,)`` (m) and frame ``E`` ``(B, n, n)`` of each move: column 0 of ``E``
    is the unit direction ``u``, the other columns span the directions across it."""
    D = np.asarray(goals, dtype=np.float64) - np.asarray(starts, dtype=np.float64)
    L = np.sqrt((D * D).sum(-1))
    if L.min() < MIN_LENGTH:
        i = int(np.argmin(L))
        raise DataError(
            f"move {i}: start and goal coincide ({starts[i].tolist()}); the learned planner "
            "plans moves between distinct points"
        )
    u = D / L[:, None]
    B, n = u.shape
    if n == 2:
        E = np.empty((B, 2, 2))
        E[:, :, 0] = u
        E[:, 0, 1] = -u[:, 1]
        E[:, 1, 1] = u[:, 0]
        return L, E
    # Householder: H e_1 = u (H = I - 2 w wᵀ / wᵀw, w = e_1 - u; the sign flip where u = e_1)
    e1 = np.zeros(n)
    e1[0] = 1.0
    w = e1[None] - u
    ww = (w * w).sum(-1)
    H = np.broadcast_to(np.eye(n), (B, n, n)).copy()
    ok = ww > 1e-24
    H[ok] -= 2.0 * w[ok, :, None] * w[ok, None, :] / ww[ok, None, None]
    return L, H


def encode(
    h: np.ndarray,
    v: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    h_max: float,
    v_max: float,
) -> np.ndarray:
    """Features ``(B, n_features)`` of rest-to-rest moves with periods ``h`` ``(B, N)`` (s) and
    accelerations ``v`` ``(B, N, n)`` (m/s²) (module docstring)."""
    _, E = move_frame(starts, goals)
    Xd = np.cumsum(h[..., None] * v, axis=1)[:, :-1]  # Ẋ_1 … Ẋ_{N-1}, (B, N-1, n)
    frame = np.einsum("bki,bij->bkj", Xd, E) / v_max  # components along the frame's columns
    B = h.shape[0]
    return np.concatenate([np.log(h / h_max), frame.transpose(0, 2, 1).reshape(B, -1)], axis=1)


def decode(
    features: np.ndarray,
    starts: np.ndarray,
    goals: np.ndarray,
    N: int,
    h_max: float,
    v_max: float,
    frame: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Periods ``h`` ``(B, N)`` (s) and velocities ``Xd`` ``(B, N+1, n)`` (m/s, at rest at
    both ends) of encoded moves; the inverse of :func:`encode` (up to round-off). ``frame``:
    the moves' :func:`move_frame` if already known."""
    F = np.asarray(features, dtype=np.float64)
    E = move_frame(starts, goals)[1] if frame is None else frame
    B, n = E.shape[0], E.shape[1]
    if F.shape != (B, n_features(N, n)):
        raise DataError(
            f"features have shape {F.shape}; {B} moves of N = {N} periods in {n} coordinates "
            f"need ({B}, {n_features(N, n)})"
        )
    h = np.asfortranarray(np.exp(F[:, :N]) * h_max)
    comp = F[:, N:].reshape(B, n, N - 1).transpose(0, 2, 1) * v_max  # (B, N-1, n)
    Xd = np.zeros((B, N + 1, n), order="F")
    np.matmul(comp, E.transpose(0, 2, 1), out=Xd[:, 1:N])  # Σ_j comp_kj E_ij
    return h, Xd


@dataclass(frozen=True)
class TrajectoryBasis:
    """Principal components of standardized move features.

    ``coef = ((F - mean) / scale) @ componentsᵀ`` and back ``F = coef @ components * scale +
    mean``; ``components`` ``(q, n_features)`` orthonormal rows, ``explained`` ``(q,)`` the
    cumulative share of the standardized variance they hold.
    """

    mean: np.ndarray
    scale: np.ndarray
    components: np.ndarray
    explained: np.ndarray

    @classmethod
    def fit(cls, F: np.ndarray, n_components: int) -> TrajectoryBasis:
        """The first ``n_components`` principal components of the rows of ``F``."""
        F = np.asarray(F, dtype=np.float64)
        if F.ndim != 2 or F.shape[0] < 2:
            raise DataError(f"a basis needs at least two moves; got features of shape {F.shape}")
        mean = F.mean(axis=0)
        std = F.std(axis=0)
        scale = np.where(std > 1e-12, std, 1.0)
        _, s, Vt = np.linalg.svd((F - mean) / scale, full_matrices=False)
        q = int(min(n_components, Vt.shape[0]))
        var = s**2
        explained = np.cumsum(var)[:q] / max(float(var.sum()), 1e-300)
        return cls(mean, scale, Vt[:q].copy(), explained)

    @property
    def n_components(self) -> int:
        return int(self.components.shape[0])

    def coefficients(self, F: np.ndarray) -> np.ndarray:
        """``(B, q)`` coefficients of features ``F`` ``(B, n_features)``."""
        return np.asarray(((np.asarray(F) - self.mean) / self.scale) @ self.components.T)

    def features(self, coef: np.ndarray) -> np.ndarray:
        """``(B, n_features)`` features of coefficients ``coef`` ``(B, q)``."""
        return np.asarray((np.asarray(coef) @ self.components) * self.scale + self.mean)

    def arrays(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "scale": self.scale,
            "components": self.components,
            "explained": self.explained,
        }

    @classmethod
    def from_arrays(cls, a: dict[str, np.ndarray]) -> TrajectoryBasis:
        return cls(a["mean"], a["scale"], a["components"], a["explained"])
