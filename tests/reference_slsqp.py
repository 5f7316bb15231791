"""Second reference (a test helper, not a test file): the SPEC §4 problem in vectorized numpy,
solved by SciPy's SLSQP.

Written from SPEC §1-4 independently of pkmpipe's machine model, of its OCP and of the CasADi
reference (``pkmpipe.reference.ipopt``). Gradients are complex-step derivatives: every formula
below is analytic (no ``abs``, ``max`` or branches on the variables), so evaluating the whole
transcription on a batch of complex perturbations ``z + i ε e_j`` gives the Jacobians exactly to
round-off in one vectorized call.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import minimize

from pkmpipe.config import Config
from pkmpipe.ocp.problem import arc_length_indices
from pkmpipe.threads import single_thread_blas

_CS_STEP = 1e-30


@dataclass(frozen=True)
class SlsqpResult:
    """One SLSQP solve: ``h`` (N,) s, ``v`` (N, 2) m/s², the criterion (17) and its weighted terms,
    the worst scaled constraint violation, SciPy's status and the iteration count."""

    success: bool
    message: str
    h: np.ndarray
    v: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    cost: float
    cost_energy: float
    cost_kinetic: float
    cost_time: float
    max_violation: float
    iterations: int
    seconds: float

    @property
    def travel_time(self) -> float:
        return float(self.h.sum())


def force_map(config: Config, X: Any, Xd: Any) -> tuple[Any, Any]:
    """SPEC eq. (6) is affine in the acceleration: ``tau = K Ẍ + o`` with ``K = J^{-T} M`` and
    ``o = J^{-T} (c + G + f_c) + tau_f(J Ẋ)``. Returns ``K`` (..., 2, 2) and ``o`` (..., 2)."""
    m = config.machine
    x = X[..., 0]
    xd, yd = Xd[..., 0], Xd[..., 1]
    L2 = m.L**2
    a = np.stack([x + m.r - m.R, x - m.r + m.R], axis=-1)
    s = np.sqrt(L2 - a**2)
    pq = -a / s  # (p, q)
    dpq = -L2 / s**3
    p, q = pq[..., 0], pq[..., 1]
    k3, k2 = m.m_s + m.m_leg / 3.0, m.m_s + m.m_leg / 2.0
    M11 = m.m_ee + 2.0 * m.m_leg / 3.0 + k3 * (pq**2).sum(-1)
    M12 = k2 * (p + q)
    M22 = m.m_ee + 2.0 * m.m_s + 2.0 * m.m_leg
    D11 = 2.0 * k3 * (pq * dpq).sum(-1)
    D12 = k2 * dpq.sum(-1)
    # c = ẋ M' Ẋ - ½ [Ẋᵀ M' Ẋ, 0],  M' = [[D11, D12], [D12, 0]]
    Dv1, Dv2 = D11 * xd + D12 * yd, D12 * xd
    sgn = 2.0 / math.pi
    fc = np.asarray(m.C_v) * Xd + np.asarray(m.C_d) * sgn * np.arctan(Xd / m.eps_f)
    b1 = xd * Dv1 - 0.5 * (Dv1 * xd + Dv2 * yd) - m.g_y * k2 * (p + q) + fc[..., 0]
    b2 = xd * Dv2 - m.g_y * (m.m_ee + m.m_leg + 2.0 * k2) + fc[..., 1]
    # J^{-T} = [[1, -q], [-1, p]] / (p - q)
    det = p - q
    K = np.stack(
        [
            np.stack([(M11 - q * M12) / det, (M12 - q * M22) / det], axis=-1),
            np.stack([(p * M12 - M11) / det, (p * M22 - M12) / det], axis=-1),
        ],
        axis=-2,
    )
    qd = pq * xd[..., None] + yd[..., None]
    fr = m.F_v * qd + m.F_c * sgn * np.arctan(qd / m.eps_f)
    o = np.stack([(b1 - q * b2) / det, (p * b2 - b1) / det], axis=-1) + fr
    return K, o


def forces(config: Config, X: Any, Xd: Any, A: Any) -> Any:
    """Actuator forces of SPEC eq. (6), ``(..., 2)`` in N, for states ``X, Ẋ`` and ``Ẍ = A``."""
    K, o = force_map(config, X, Xd)
    return (K @ A[..., None])[..., 0] + o


def condition_number(config: Config, x: Any) -> Any:
    m = config.machine
    L2 = m.L**2
    a1, a2 = x + m.r - m.R, x - m.r + m.R
    p, q = -a1 / np.sqrt(L2 - a1**2), -a2 / np.sqrt(L2 - a2**2)
    A = p**2 + q**2 + 2.0
    sB = np.sqrt((p**2 + q**2) ** 2 + 8.0 * p * q + 4.0)
    return np.sqrt((A + sB) / (A - sB))


def _two_sided(u: Any, lo: Any, hi: Any) -> Any:
    """``lo <= u <= hi`` as one row ``1 - ((u - mid) / half)² >= 0``: the same feasible set
    with half the rows in SLSQP's subproblem."""
    mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
    return 1.0 - ((u - mid) / half) ** 2


def rollout(h: Any, v: Any, X0: np.ndarray, Xd0: np.ndarray) -> tuple[Any, Any]:
    """Exact integration of ``Ẍ = v``: ``h`` (B, N), ``v`` (B, N, 2) -> ``X, Ẋ`` (B, N+1, 2)."""
    hv = h[..., None] * v
    zero = np.zeros_like(hv[:, :1])
    Xd = Xd0 + np.concatenate([zero, np.cumsum(hv, axis=1)], axis=1)
    dX = h[..., None] * Xd[:, :-1] + 0.5 * h[..., None] * hv
    X = X0 + np.concatenate([zero, np.cumsum(dX, axis=1)], axis=1)
    return X, Xd


class _Transcription:
    """Cost and scaled constraints on a batch of decision vectors ``z`` (B, n).

    SLSQP works on the periods and the *sample velocities* ``z = (h, Ẋ_1 … Ẋ_{N-1})``, with
    ``Ẋ_0 = 0``, ``Ẋ_N = 0`` and ``v_k = (Ẋ_{k+1} - Ẋ_k) / h_k``: the same problem (for constant
    ``v_k`` the exact rollout is ``X_{k+1} = X_k + h_k (Ẋ_k + Ẋ_{k+1}) / 2``), but the velocity
    limit becomes a bound and the final rest an identity, which a quasi-Newton active-set method
    handles far better than the rows they are in the ``(h, v)`` form.
    """

    def __init__(
        self,
        config: Config,
        start: np.ndarray,
        goal: np.ndarray,
        passages: np.ndarray,
        indices: tuple[int, ...],
        energy_only: bool,
        form: str = "velocity",
    ) -> None:
        self.cfg = config
        self.N = config.problem.N
        self.start, self.goal = start, goal
        self.passages, self.indices = passages, list(indices)
        self.energy_only = energy_only
        self.form = form
        self.nh = 0 if energy_only else self.N
        self._vkey = self._jkey = b""
        self._vals: tuple[float, np.ndarray, np.ndarray] = (0.0, np.zeros(0), np.zeros(0))
        self._jacs: tuple[np.ndarray, np.ndarray, np.ndarray] = (np.zeros(0),) * 3

    def bounds(self) -> list[tuple[float, float]]:
        lim = self.cfg.limits
        if self.form == "acceleration":
            return [(lim.h_min, lim.h_max)] * self.nh + [(-lim.a_max, lim.a_max)] * (2 * self.N)
        return [(lim.h_min, lim.h_max)] * self.nh + [(-lim.v_max, lim.v_max)] * (2 * self.N - 2)

    def pack(self, h: np.ndarray | None, v: np.ndarray) -> np.ndarray:
        """``(h, v)`` -> ``z`` (the sample velocities of the rollout)."""
        if self.energy_only or h is None:
            h = np.full(self.N, self.cfg.limits.T_max / self.N)
        if self.form == "acceleration":
            vz = np.asarray(v, dtype=float).ravel()
            return vz if self.energy_only else np.concatenate([h, vz])
        _, Xd = rollout(
            np.asarray(h, dtype=float)[None],
            np.asarray(v, dtype=float)[None],
            self.start,
            np.zeros(2),
        )
        W = Xd[0, 1:-1].ravel()
        return W if self.energy_only else np.concatenate([h, W])

    def split(self, z: Any) -> tuple[Any, Any, Any, Any]:
        """``h`` (B, N), ``v`` (B, N, 2), ``X`` and ``Ẋ`` (B, N+1, 2) of ``z``."""
        B, N = z.shape[0], self.N
        if self.energy_only:
            h = np.full((B, N), self.cfg.limits.T_max / N, dtype=z.dtype)
        else:
            h = z[:, :N]
        if self.form == "acceleration":
            v = z[:, self.nh :].reshape(B, N, 2)
            X, Xd = rollout(h, v, self.start, np.zeros(2))
            return h, v, X, Xd
        zero = np.zeros((B, 1, 2), dtype=z.dtype)
        Xd = np.concatenate([zero, z[:, self.nh :].reshape(B, N - 1, 2), zero], axis=1)
        v = (Xd[:, 1:] - Xd[:, :-1]) / h[..., None]
        steps = 0.5 * h[..., None] * (Xd[:, :-1] + Xd[:, 1:])
        X = self.start + np.concatenate([zero, np.cumsum(steps, axis=1)], axis=1)
        return h, v, X, Xd

    def terms(self, z: Any) -> tuple[Any, Any, Any, Any, Any, Any]:
        """Weighted cost terms (B, 3) and ``h, v, X, Ẋ``, forces ``tau^-, tau^+`` (B, N, 2)."""
        cfg, lim = self.cfg, self.cfg.limits
        h, v, X, Xd = self.split(z)
        K, o = force_map(cfg, X, Xd)
        tm = (K[:, :-1] @ v[..., None])[..., 0] + o[:, :-1]
        tp = (K[:, 1:] @ v[..., None])[..., 0] + o[:, 1:]
        tmax = np.asarray(lim.tau_max)
        em = ((tm / tmax) ** 2).sum(-1)
        ep = ((tp / tmax) ** 2).sum(-1)
        a, b = Xd[:, :-1], Xd[:, 1:]
        if cfg.cost.quadrature == "left":
            energy = (h * em).sum(-1)
            kin = (h * (a**2).sum(-1)).sum(-1) / lim.v_max**2
        else:
            energy = (0.5 * h * (em + ep)).sum(-1)
            # ∫ of the linear velocity squared over the period
            kin = (h * (a * a + a * b + b * b).sum(-1) / 3.0).sum(-1) / lim.v_max**2
        w_t = 0.0 if self.energy_only else cfg.cost.w_t
        terms = np.stack([cfg.cost.w_e * energy, cfg.cost.w_v * kin, w_t * h.sum(-1)], axis=-1)
        return terms, h, v, X, Xd, np.concatenate([tm, tp], axis=1)

    def all(self, z: Any) -> tuple[Any, Any, Any]:
        """Cost (B,), equalities (B, 2), inequalities ``>= 0`` (B, m), all scaled."""
        cfg, lim, ws = self.cfg, self.cfg.limits, self.cfg.workspace
        terms, h, v, X, Xd, tau = self.terms(z)
        B = len(z)
        eq = X[:, -1] - self.goal
        if self.form == "acceleration":
            eq = np.concatenate([eq, Xd[:, -1] / lim.v_max], axis=-1)
        lo, hi = np.array([ws.x_min, ws.y_min]), np.array([ws.x_max, ws.y_max])
        parts = [
            _two_sided(tau, np.asarray(lim.tau_min), np.asarray(lim.tau_max)).reshape(B, -1),
            _two_sided(v, -lim.a_max, lim.a_max).reshape(B, -1),
            _two_sided(X[:, 1:-1], lo, hi).reshape(B, -1),
            _two_sided(condition_number(cfg, X[:, 1:, 0]), lim.kappa_min, lim.kappa_max),
        ]
        if self.form == "acceleration":
            parts.append(_two_sided(Xd[:, 1:-1], -lim.v_max, lim.v_max).reshape(B, -1))
        if not self.energy_only:
            parts.append(1.0 - h.sum(-1, keepdims=True) / lim.T_max)
        if self.indices:
            d2 = ((X[:, self.indices] - self.passages) ** 2).sum(-1)
            parts.append(1.0 - d2 / lim.tol_pass**2)
        return terms.sum(-1), eq, np.concatenate(parts, axis=-1)

    def _values(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        key = z.tobytes()
        if key != self._vkey:
            f, eq, ineq = self.all(z[None])
            self._vkey, self._vals = key, (float(f[0]), eq[0], ineq[0])
        return self._vals

    def _jacobians(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Complex-step gradient and Jacobians at ``z`` (cached: SLSQP asks for each)."""
        key = z.tobytes()
        if key != self._jkey:
            n = z.size
            Z = np.tile(z.astype(complex), (n, 1)) + 1j * _CS_STEP * np.eye(n)
            f, eq, ineq = self.all(Z)
            self._jkey = key
            self._jacs = (f.imag / _CS_STEP, eq.imag.T / _CS_STEP, ineq.imag.T / _CS_STEP)
        return self._jacs

    def fun(self, z: np.ndarray) -> float:
        return self._values(z)[0]

    def eq(self, z: np.ndarray) -> np.ndarray:
        return self._values(z)[1]

    def ineq(self, z: np.ndarray) -> np.ndarray:
        return self._values(z)[2]

    def grad(self, z: np.ndarray) -> np.ndarray:
        return self._jacobians(z)[0]

    def eq_jac(self, z: np.ndarray) -> np.ndarray:
        return self._jacobians(z)[1]

    def ineq_jac(self, z: np.ndarray) -> np.ndarray:
        return self._jacobians(z)[2]


def max_violation(
    config: Config,
    h: np.ndarray,
    v: np.ndarray,
    X: np.ndarray,
    Xd: np.ndarray,
    tau: np.ndarray,
    goal: np.ndarray,
    passages: np.ndarray,
    indices: Sequence[int],
    energy_only: bool,
) -> float:
    """Worst violation, each constraint scaled by its limit (one-sided, real arrays)."""
    lim, ws = config.limits, config.workspace
    lo, hi = np.array([ws.x_min, ws.y_min]), np.array([ws.x_max, ws.y_max])
    tmax, tmin = np.asarray(lim.tau_max), np.asarray(lim.tau_min)
    kap = condition_number(config, X[:, 0])
    v_list = [
        np.abs(X[-1] - goal),
        np.abs(Xd[-1]) / lim.v_max,
        (tau - tmax) / np.abs(tmax),
        (tmin - tau) / np.abs(tmin),
        np.abs(v) / lim.a_max - 1.0,
        np.abs(Xd) / lim.v_max - 1.0,
        (lo - X) / (hi - lo),
        (X - hi) / (hi - lo),
        kap / lim.kappa_max - 1.0,
    ]
    if not energy_only:
        v_list += [(lim.h_min - h) / lim.h_min, h / lim.h_max - 1.0, [h.sum() / lim.T_max - 1.0]]
    if len(indices):
        v_list.append(np.hypot(*(X[list(indices)] - passages).T) / lim.tol_pass - 1.0)
    return max(0.0, *(float(np.max(a)) for a in v_list))


def initial_guess(
    config: Config,
    start: np.ndarray,
    goal: np.ndarray,
    passages: np.ndarray,
    indices: Sequence[int],
    energy_only: bool,
    time_factor: float = 1.5,
) -> tuple[np.ndarray, np.ndarray]:
    """Equal periods; per axis the least-norm ``v`` through the passages to the goal at rest
    (by the discrete rollout's linear map); travel time ``time_factor × length / v_max``.
    Returns ``h`` (N,) s and ``v`` (N, 2) m/s²."""
    lim, N = config.limits, config.problem.N
    if energy_only:
        T = lim.T_max
    else:
        poly = np.vstack([start, passages.reshape(-1, 2), goal])
        length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
        T = float(
            np.clip(time_factor * length / lim.v_max, N * lim.h_min, min(lim.T_max, N * lim.h_max))
        )
    h = np.full(N, T / N)
    # the rollout is linear in v for fixed h: read its matrix off unit inputs
    basis = np.eye(2 * N).reshape(2 * N, N, 2)
    X, Xd = rollout(np.tile(h, (2 * N, 1)), basis, np.zeros(2), np.zeros(2))
    rows = [X[:, -1], Xd[:, -1], *(X[:, k] for k in indices)]
    A = np.concatenate([r.T for r in rows], axis=0)  # (2 (2 + P), 2N)
    b = np.concatenate([goal - start, np.zeros(2), *(p - start for p in passages.reshape(-1, 2))])
    v = np.linalg.lstsq(A, b, rcond=None)[0].reshape(N, 2)
    return h, np.clip(v, -lim.a_max, lim.a_max)


def solve_slsqp(
    config: Config,
    start: Sequence[float],
    goal: Sequence[float],
    passages: Sequence[Sequence[float]] = (),
    passage_indices: Sequence[int] = (),
    energy_only: bool = False,
    x0: tuple[np.ndarray | None, np.ndarray] | None = None,
    maxiter: int = 4000,
    ftol: float = 1e-10,
    form: str = "auto",
    restart: int = 200,
) -> SlsqpResult:
    """Solve the SPEC §4 problem (rest at both ends) with SLSQP.

    ``x0 = (h, v)`` (``h`` may be ``None`` for energy-only) or the least-norm guess of
    :func:`initial_guess`; ``passage_indices`` empty: by arc length.
    """
    N = config.problem.N
    s = np.asarray(start, dtype=float)
    g = np.asarray(goal, dtype=float)
    pts = np.asarray(passages, dtype=float).reshape(-1, 2)
    idx = tuple(int(k) for k in passage_indices)
    if len(pts) and not idx:
        idx = arc_length_indices((s[0], s[1]), [(p[0], p[1]) for p in pts], (g[0], g[1]), N)
    if form == "auto":
        form = "velocity" if len(pts) else "acceleration"
    tr = _Transcription(config, s, g, pts, idx, energy_only, form=form)
    if x0 is None:
        x0 = initial_guess(config, s, g, pts, idx, energy_only)
    bounds = tr.bounds()
    lo, hi = np.array(bounds).T
    z0 = np.clip(tr.pack(*x0), lo, hi)
    started = time.perf_counter()
    # SLSQP's quasi-Newton matrix goes stale on this problem (nearby optima, sharp friction
    # smoothing): restart it from the current iterate every `restart` iterations
    z, nit, res = z0, 0, None
    # trial points of the line search may leave the legs' reach (nan): SLSQP backs off
    with single_thread_blas(), np.errstate(invalid="ignore", divide="ignore"):
        while nit < maxiter:
            res = minimize(
                tr.fun,
                z,
                jac=tr.grad,
                method="SLSQP",
                bounds=bounds,
                constraints=[
                    {"type": "eq", "fun": tr.eq, "jac": tr.eq_jac},
                    {"type": "ineq", "fun": tr.ineq, "jac": tr.ineq_jac},
                ],
                options={"maxiter": min(restart, maxiter - nit), "ftol": ftol},
            )
            nit += int(res.nit)
            z = np.clip(res.x, lo, hi)
            if res.success or res.status != 9:  # 9: iteration limit
                break
    seconds = time.perf_counter() - started
    assert res is not None
    terms, h, v, X, Xd, tau = (a[0] for a in tr.terms(z[None]))
    return SlsqpResult(
        success=bool(res.success),
        message=str(res.message),
        h=h,
        v=v,
        X=X,
        Xd=Xd,
        cost=float(terms.sum()),
        cost_energy=float(terms[0]),
        cost_kinetic=float(terms[1]),
        cost_time=float(terms[2]),
        max_violation=max_violation(config, h, v, X, Xd, tau, g, pts, idx, energy_only),
        iterations=nit,
        seconds=seconds,
    )
