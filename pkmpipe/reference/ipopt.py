"""Reference solver: the optimal control problem of SPEC §4 transcribed in CasADi, solved by IPOPT.

This is an *independent* transcription, written from SPEC §1-4 and sharing no code with
pkmpipe's machine model or its OCP: it exists to check and benchmark the ALD solver.

Transcription (SPEC §4, ``exact`` integration of the decoupled system ``Ẍ = v``):

- variables ``h`` (N,) in s and ``v`` (N, 2) in m/s² (``h`` is dropped, frozen at
  ``T_max / N``, for an energy-only problem); ``h`` and ``v`` are bounds;
- ``X_{k+1} = X_k + h_k Ẋ_k + ½ h_k² v_k``, ``Ẋ_{k+1} = Ẋ_k + h_k v_k``;
- forces at both ends of every interval, ``tau_k^- = tau(X_k, Ẋ_k, v_k)`` and
  ``tau_k^+ = tau(X_{k+1}, Ẋ_{k+1}, v_k)``, ``tau`` of SPEC §2 eq. (6);
- cost (17), the kinetic integral in closed form for the linear velocity, or the paper's
  left-point rule (``cost.quadrature = "left"``);
- constraints scaled to O(1) by their limits: final state (equality), forces, workspace box,
  per-axis velocity, condition number, travel time, passages ``|X_{k_l} - p_l|² / tol² ≤ 1``.

The NLP is built once per :class:`IpoptPlanner` (start, start velocity, goal, passage points and
the passage samples, as one-hot selectors, are NLP parameters), with exact Hessians by CasADi's
automatic differentiation; every :meth:`IpoptPlanner.solve` only runs IPOPT.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError
from pkmpipe.ocp.problem import PlanningProblem, arc_length_indices
from pkmpipe.reference import _openblas_thread_controls, single_thread_blas

Point = tuple[float, float]

#: Scaled slack under which a constraint counts as active.
ACTIVE_TOL = 1e-5

VIOLATION_KINDS = (
    "period",
    "acceleration",
    "final_state",
    "force",
    "workspace",
    "velocity",
    "conditioning",
    "travel_time",
    "passage",
)


def _casadi() -> Any:
    try:
        import casadi
    except ImportError as e:
        raise ImportError(
            "the IPOPT reference planner needs casadi (with IPOPT): "
            "pip install 'pkmpipe[bench]' or pip install casadi"
        ) from e
    return casadi


@dataclass(frozen=True)
class Evaluation:
    """A trajectory ``(h, v)`` rolled out and evaluated with the reference transcription.

    Attributes
    ----------
    h : (N,) array, s
    v : (N, 2) array, m/s²
    X, Xd : (N+1, 2) arrays, m and m/s
    tau_start, tau_end : (N, 2) arrays, N
        ``tau_k^-`` and ``tau_k^+``.
    kappa : (N+1,) array
    cost, cost_energy, cost_kinetic, cost_time : float
        The criterion (17) and its three weighted terms (``cost`` is their sum).
    violations : dict
        Worst scaled violation per constraint kind (0 where satisfied), keys
        :data:`VIOLATION_KINDS`.
    active : dict
        Number of active constraints per kind (scaled slack below :data:`ACTIVE_TOL`), plus
        ``h_max`` and ``h_min``: the number of periods at those bounds.
    passage_errors : (P,) array, m
        ``|X_{k_l} - p_l|``.
    """

    h: np.ndarray
    v: np.ndarray
    X: np.ndarray
    Xd: np.ndarray
    tau_start: np.ndarray
    tau_end: np.ndarray
    kappa: np.ndarray
    cost: float
    cost_energy: float
    cost_kinetic: float
    cost_time: float
    violations: dict[str, float]
    active: dict[str, int]
    passage_errors: np.ndarray

    @property
    def max_violation(self) -> float:
        return max(self.violations.values())

    @property
    def travel_time(self) -> float:
        return float(np.sum(self.h))


@dataclass(frozen=True)
class IpoptResult:
    """One IPOPT solve: IPOPT's status and the solution evaluated by :class:`Evaluation`.

    ``success`` is IPOPT's own (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``);
    ``status`` its return status string; ``iterations`` its iteration count; ``seconds`` the
    wall-clock time of the IPOPT call (the NLP is built beforehand, once per planner),
    ``cpu_seconds`` the process CPU time of the call.
    """

    success: bool
    status: str
    evaluation: Evaluation
    iterations: int
    seconds: float
    cpu_seconds: float
    stats: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def h(self) -> np.ndarray:
        return self.evaluation.h

    @property
    def v(self) -> np.ndarray:
        return self.evaluation.v

    @property
    def X(self) -> np.ndarray:
        return self.evaluation.X

    @property
    def Xd(self) -> np.ndarray:
        return self.evaluation.Xd

    @property
    def tau_start(self) -> np.ndarray:
        return self.evaluation.tau_start

    @property
    def tau_end(self) -> np.ndarray:
        return self.evaluation.tau_end

    @property
    def cost(self) -> float:
        return self.evaluation.cost

    @property
    def cost_energy(self) -> float:
        return self.evaluation.cost_energy

    @property
    def cost_kinetic(self) -> float:
        return self.evaluation.cost_kinetic

    @property
    def cost_time(self) -> float:
        return self.evaluation.cost_time

    @property
    def max_violation(self) -> float:
        return self.evaluation.max_violation

    @property
    def violations(self) -> dict[str, float]:
        return self.evaluation.violations

    @property
    def active(self) -> dict[str, int]:
        return self.evaluation.active

    @property
    def travel_time(self) -> float:
        return self.evaluation.travel_time


# --- the machine, from SPEC §1-2, for CasADi SX scalars ---------------------------------------


def _actuator_forces(ca: Any, config: Config, X: Any, Xd: Any, A: Any) -> tuple[Any, Any]:
    """SPEC eq. (6) for one state ``(X, Ẋ)`` and acceleration ``Ẍ = A`` (SX 2-lists), in N."""
    m = config.machine
    x, _y = X
    xd, yd = Xd
    L2 = m.L**2
    a1, a2 = x + m.r - m.R, x - m.r + m.R
    s1, s2 = ca.sqrt(L2 - a1**2), ca.sqrt(L2 - a2**2)
    p, q = -a1 / s1, -a2 / s2
    dp, dq = -L2 / s1**3, -L2 / s2**3
    k3 = m.m_s + m.m_leg / 3.0
    k2 = m.m_s + m.m_leg / 2.0
    M11 = m.m_ee + 2.0 * m.m_leg / 3.0 + k3 * (p**2 + q**2)
    M12 = k2 * (p + q)
    M22 = m.m_ee + 2.0 * m.m_s + 2.0 * m.m_leg
    D11 = 2.0 * k3 * (p * dp + q * dq)
    D12 = k2 * (dp + dq)
    DXd1 = D11 * xd + D12 * yd
    DXd2 = D12 * xd
    quad = DXd1 * xd + DXd2 * yd
    c1 = xd * DXd1 - 0.5 * quad
    c2 = xd * DXd2
    G1 = -m.g_y * k2 * (p + q)
    G2 = -m.g_y * (m.m_ee + m.m_leg) - 2.0 * m.g_y * k2
    sgn = 2.0 / math.pi
    fc1 = m.C_v[0] * xd + m.C_d[0] * sgn * ca.atan(xd / m.eps_f)
    fc2 = m.C_v[1] * yd + m.C_d[1] * sgn * ca.atan(yd / m.eps_f)
    F1 = M11 * A[0] + M12 * A[1] + c1 + G1 + fc1
    F2 = M12 * A[0] + M22 * A[1] + c2 + G2 + fc2
    det = p - q
    qd1, qd2 = p * xd + yd, q * xd + yd
    tau1 = (F1 - q * F2) / det + m.F_v * qd1 + m.F_c * sgn * ca.atan(qd1 / m.eps_f)
    tau2 = (p * F2 - F1) / det + m.F_v * qd2 + m.F_c * sgn * ca.atan(qd2 / m.eps_f)
    return tau1, tau2


def _condition_number(ca: Any, config: Config, x: Any) -> Any:
    m = config.machine
    L2 = m.L**2
    a1, a2 = x + m.r - m.R, x - m.r + m.R
    p, q = -a1 / ca.sqrt(L2 - a1**2), -a2 / ca.sqrt(L2 - a2**2)
    A = p**2 + q**2 + 2.0
    sB = ca.sqrt((p**2 + q**2) ** 2 + 8.0 * p * q + 4.0)
    return ca.sqrt((A + sB) / (A - sB))


# --- the planner ------------------------------------------------------------------------------


class IpoptPlanner:
    """The SPEC §4 problem for one configuration and passage count, built once, solved by IPOPT.

    Parameters
    ----------
    config : Config
        Machine, limits, workspace, cost (weights and quadrature) and ``problem.N``. The
        transcription integrates ``Ẍ = v`` exactly, whatever ``problem.integrator`` (all
        integrators agree to round-off there, SPEC §3); a decoupled contact term
        (``C_dec f_c ≠ 0``) is therefore refused.
    n_passages : int
        Number of imposed passages (their points and samples are given to :meth:`solve`).
    energy_only : bool
        Paper Fig. 8: ``w_t = 0`` and the periods frozen, equal, at ``T_max / N``.
    tol : float
        IPOPT's ``tol`` and ``constr_viol_tol`` (on the scaled problem).
    max_iter : int
        IPOPT's iteration cap.
    warm_start : bool
        Tune IPOPT to start at a (near-)solution, e.g. another solver's: initial point barely
        pushed off the bounds and a tiny initial barrier parameter, so that IPOPT stays in that
        point's basin (the problem has nearby local optima, SPEC §4).
    ipopt_options : dict, optional
        Extra IPOPT options (without the ``ipopt.`` prefix), e.g. ``{"linear_solver": "ma27"}``.
    """

    def __init__(
        self,
        config: Config,
        n_passages: int = 0,
        energy_only: bool = False,
        *,
        tol: float = 1e-10,
        max_iter: int = 3000,
        warm_start: bool = False,
        ipopt_options: dict[str, Any] | None = None,
    ) -> None:
        N = config.problem.N
        if not 0 <= n_passages <= N - 1:
            raise ConfigError(
                f"n_passages = {n_passages} is not allowed: it must lie in 0 … N-1 = {N - 1}"
            )
        m = config.machine
        if m.has_contact and any(c != 0.0 for c in m.C_dec):
            raise ConfigError(
                f"machine.C_dec = {list(m.C_dec)} with a contact force: the reference "
                "transcription integrates Ẍ = v exactly and needs C_dec f_c = 0"
            )
        lim = config.limits
        if energy_only and not lim.h_min <= lim.T_max / N <= lim.h_max:
            raise ConfigError(
                f"energy-only periods T_max / N = {lim.T_max / N:.4g} s lie outside "
                f"[limits.h_min, limits.h_max] = [{lim.h_min}, {lim.h_max}]"
            )
        self.config = config
        self.n_passages = n_passages
        self.energy_only = energy_only
        self.tol = tol
        self.max_iter = max_iter
        self._ipopt_options = (
            {"bound_push": 1e-9, "bound_frac": 1e-9, "mu_init": 1e-9} if warm_start else {}
        )
        self._ipopt_options.update(ipopt_options or {})
        started = time.perf_counter()
        self._build(_casadi())
        # IPOPT's linear algebra (MUMPS on casadi's OpenBLAS) runs on one thread: the KKT
        # systems are small, and BLAS threads would only compete with the caller's work
        self._blas = _openblas_thread_controls()
        #: Wall-clock seconds spent building the NLP and IPOPT's solver object.
        self.build_seconds = time.perf_counter() - started

    @property
    def N(self) -> int:
        return self.config.problem.N

    # --- construction ---------------------------------------------------------------------

    def _build(self, ca: Any) -> None:
        cfg = self.config
        lim, ws, cost = cfg.limits, cfg.workspace, cfg.cost
        N, P = self.N, self.n_passages
        nh = 0 if self.energy_only else N
        w = ca.SX.sym("w", nh + 2 * N)
        par = ca.SX.sym("par", 6 + 2 * P + P * (N + 1))
        if self.energy_only:
            h = [lim.T_max / N] * N
        else:
            h = [w[k] for k in range(N)]
        v = [(w[nh + 2 * k], w[nh + 2 * k + 1]) for k in range(N)]
        start = (par[0], par[1])
        xd0 = (par[2], par[3])
        goal = (par[4], par[5])
        pts = [(par[6 + 2 * l], par[7 + 2 * l]) for l in range(P)]
        sel0 = 6 + 2 * P

        # exact integration of X'' = v over each period
        X = [start]
        Xd = [xd0]
        for k in range(N):
            (x, y), (xd, yd), (ax, ay), hk = X[k], Xd[k], v[k], h[k]
            X.append((x + hk * xd + 0.5 * hk**2 * ax, y + hk * yd + 0.5 * hk**2 * ay))
            Xd.append((xd + hk * ax, yd + hk * ay))
        tau_m = [_actuator_forces(ca, cfg, X[k], Xd[k], v[k]) for k in range(N)]
        tau_p = [_actuator_forces(ca, cfg, X[k + 1], Xd[k + 1], v[k]) for k in range(N)]
        kappa = [_condition_number(ca, cfg, X[k][0]) for k in range(N + 1)]

        def e(tau: tuple[Any, Any]) -> Any:
            return (tau[0] / lim.tau_max[0]) ** 2 + (tau[1] / lim.tau_max[1]) ** 2

        w_t = 0.0 if self.energy_only else cost.w_t
        vm2 = lim.v_max**2
        energy = 0
        kinetic = 0
        for k in range(N):
            hk, (xd, yd), (ax, ay) = h[k], Xd[k], v[k]
            if cost.quadrature == "left":
                energy += hk * e(tau_m[k])
                kinetic += hk * (xd**2 + yd**2) / vm2
            else:
                energy += 0.5 * hk * (e(tau_m[k]) + e(tau_p[k]))
                # ∫_0^h (Ẋ + t v)² dt = Ẋ² h + Ẋ v h² + v² h³ / 3, per axis
                kinetic += (
                    (xd**2 + yd**2) * hk + (xd * ax + yd * ay) * hk**2 + (ax**2 + ay**2) * hk**3 / 3
                ) / vm2
        time_total = sum(h[1:], h[0])
        f = cost.w_e * energy + cost.w_v * kinetic + w_t * time_total

        # constraints, scaled to O(1) by their limits
        g: list[Any] = []
        lbg: list[float] = []
        ubg: list[float] = []

        def add(expr: Any, lo: float, hi: float) -> None:
            g.append(expr)
            lbg.append(lo)
            ubg.append(hi)

        add(X[N][0] - goal[0], 0.0, 0.0)
        add(X[N][1] - goal[1], 0.0, 0.0)
        add(Xd[N][0] / lim.v_max, 0.0, 0.0)
        add(Xd[N][1] / lim.v_max, 0.0, 0.0)
        ts = [max(abs(lim.tau_min[i]), abs(lim.tau_max[i])) for i in range(2)]
        for tau in (*tau_m, *tau_p):
            for i in range(2):
                add(tau[i] / ts[i], lim.tau_min[i] / ts[i], lim.tau_max[i] / ts[i])
        wx, wy = ws.x_max - ws.x_min, ws.y_max - ws.y_min
        # X_0 and Ẋ_0 are data and X_N, Ẋ_N are fixed: bound the interior samples
        for k in range(1, N):
            add((X[k][0] - ws.x_min) / wx, 0.0, 1.0)
            add((X[k][1] - ws.y_min) / wy, 0.0, 1.0)
            add(Xd[k][0] / lim.v_max, -1.0, 1.0)
            add(Xd[k][1] / lim.v_max, -1.0, 1.0)
        for k in range(1, N + 1):
            add(kappa[k] / lim.kappa_max, lim.kappa_min / lim.kappa_max, 1.0)
        if not self.energy_only:
            add(time_total / lim.T_max, -math.inf, 1.0)
        for l in range(P):
            sel = [par[sel0 + l * (N + 1) + k] for k in range(N + 1)]
            xk = sum((sel[k] * X[k][0] for k in range(1, N + 1)), sel[0] * X[0][0])
            yk = sum((sel[k] * X[k][1] for k in range(1, N + 1)), sel[0] * X[0][1])
            if lim.tol_pass > 0.0:
                add(((xk - pts[l][0]) ** 2 + (yk - pts[l][1]) ** 2) / lim.tol_pass**2, -math.inf, 1.0)
            else:
                add(xk - pts[l][0], 0.0, 0.0)
                add(yk - pts[l][1], 0.0, 0.0)

        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        lbx = [lim.h_min] * nh + [-lim.a_max] * (2 * N)
        ubx = [lim.h_max] * nh + [lim.a_max] * (2 * N)
        self._lbx = np.array(lbx)
        self._ubx = np.array(ubx)
        self._nh = nh
        self._npar = par.shape[0]

        nlp = {"x": w, "p": par, "f": f, "g": ca.vertcat(*g)}
        opts = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": self.tol,
            "ipopt.constr_viol_tol": self.tol,
            "ipopt.max_iter": self.max_iter,
        }
        opts.update({f"ipopt.{k}": val for k, val in self._ipopt_options.items()})
        self._solver = ca.nlpsol("pkm_reference", "ipopt", nlp, opts)

        def mat(rows: Sequence[Sequence[Any]]) -> Any:
            return ca.vertcat(*[ca.horzcat(*r) for r in rows])

        self._traj = ca.Function(
            "pkm_reference_traj",
            [w, par],
            [
                ca.vertcat(*h) if nh else ca.DM(h),
                mat(v),
                mat(X),
                mat(Xd),
                mat(tau_m),
                mat(tau_p),
                ca.vertcat(*kappa),
                ca.vertcat(cost.w_e * energy, cost.w_v * kinetic, w_t * time_total),
            ],
        )

    # --- inputs ---------------------------------------------------------------------------

    def _parameters(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        passages: Sequence[Sequence[float]] | np.ndarray,
        passage_indices: Sequence[int],
        start_velocity: Sequence[float],
    ) -> tuple[np.ndarray, tuple[int, ...], np.ndarray]:
        N, P = self.N, self.n_passages
        pts = np.asarray(passages, dtype=float).reshape(-1, 2)
        if len(pts) != P:
            raise ConfigError(
                f"{len(pts)} passages given to a planner built for n_passages = {P}"
            )
        s = np.asarray(start, dtype=float).reshape(2)
        gl = np.asarray(goal, dtype=float).reshape(2)
        if len(passage_indices) == 0 and P > 0:
            idx = arc_length_indices(
                (float(s[0]), float(s[1])),
                [(float(p[0]), float(p[1])) for p in pts],
                (float(gl[0]), float(gl[1])),
                N,
            )
        else:
            idx = tuple(int(k) for k in passage_indices)
        if len(idx) != P:
            raise ConfigError(f"passage_indices has {len(idx)} entries for {P} passages")
        if any(not 1 <= k <= N - 1 for k in idx) or any(b <= a for a, b in itertools.pairwise(idx)):
            raise ConfigError(
                f"passage_indices = {list(idx)} must be strictly increasing in 1 … {N - 1}"
            )
        sel = np.zeros((P, N + 1))
        sel[np.arange(P), idx] = 1.0
        xd0 = np.asarray(start_velocity, dtype=float).reshape(2)
        par = np.concatenate([s, xd0, gl, pts.ravel(), sel.ravel()])
        return par, idx, pts

    def _pack(self, h: np.ndarray | None, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float).reshape(self.N, 2)
        if self._nh == 0:
            return v.ravel()
        if h is None:
            raise ConfigError("x0 needs the periods h for a time-energy problem")
        return np.concatenate([np.asarray(h, dtype=float).reshape(self.N), v.ravel()])

    def initial_guess(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        passages: Sequence[Sequence[float]] | np.ndarray = (),
        passage_indices: Sequence[int] = (),
        start_velocity: Sequence[float] = (0.0, 0.0),
    ) -> tuple[np.ndarray, np.ndarray]:
        """Equal periods and the minimum-norm accelerations that reach the goal at rest through
        the passage points; the travel time ``1.6 × polyline length / v_max`` (the minimum-norm
        profile peaks near 1.5 × the mean speed), within ``[N h_min, min(T_max, N h_max)]``.
        Returns ``h`` (N,) in s and ``v`` (N, 2) in m/s²."""
        _, idx, pts = self._parameters(start, goal, passages, passage_indices, start_velocity)
        lim, N = self.config.limits, self.N
        s = np.asarray(start, dtype=float)
        gl = np.asarray(goal, dtype=float)
        xd0 = np.asarray(start_velocity, dtype=float)
        if self.energy_only:
            T = lim.T_max
        else:
            poly = np.vstack([s, pts, gl])
            length = float(np.sum(np.hypot(*np.diff(poly, axis=0).T)))
            T = min(max(1.6 * length / lim.v_max, N * lim.h_min), lim.T_max, N * lim.h_max)
        hk = T / N
        j = np.arange(N)
        # X_k = X_0 + k h Ẋ_0 + h² Σ_{j<k} (k - j - ½) v_j,   Ẋ_k = Ẋ_0 + h Σ_{j<k} v_j
        rows = [hk**2 * (N - j - 0.5), hk * np.ones(N)]
        rhs = [gl - s - N * hk * xd0, -xd0]
        for l, k in enumerate(idx):
            rows.append(hk**2 * np.where(j < k, k - j - 0.5, 0.0))
            rhs.append(pts[l] - s - k * hk * xd0)
        A = np.vstack(rows)
        v = np.linalg.lstsq(A, np.vstack(rhs), rcond=None)[0]
        v = np.clip(v, -lim.a_max, lim.a_max)
        return np.full(N, hk), v

    # --- evaluation and solve -------------------------------------------------------------

    def evaluate(
        self,
        h: np.ndarray | None,
        v: np.ndarray,
        start: Sequence[float],
        goal: Sequence[float],
        passages: Sequence[Sequence[float]] | np.ndarray = (),
        passage_indices: Sequence[int] = (),
        start_velocity: Sequence[float] = (0.0, 0.0),
    ) -> Evaluation:
        """Roll out ``(h, v)`` and evaluate cost and scaled violations with this transcription.

        ``h`` (N,) in s (ignored, may be ``None``, for an energy-only planner) and ``v``
        (N, 2) in m/s². Use it to judge another solver's solution on equal terms.
        """
        par, idx, pts = self._parameters(start, goal, passages, passage_indices, start_velocity)
        z = self._pack(h, v)
        return self._evaluate(z, par, idx, pts, np.asarray(goal, dtype=float))

    def _evaluate(
        self, z: np.ndarray, par: np.ndarray, idx: tuple[int, ...], pts: np.ndarray, goal: np.ndarray
    ) -> Evaluation:
        out = [np.asarray(o, dtype=float) for o in self._traj(z, par)]
        h, v, X, Xd, tm, tp, kappa, terms = out
        h, kappa, terms = h.ravel(), kappa.ravel(), terms.ravel()
        violations, active, perr = _violations(
            self.config, self.energy_only, h, v, X, Xd, tm, tp, kappa, goal, idx, pts
        )
        return Evaluation(
            h=h,
            v=v,
            X=X,
            Xd=Xd,
            tau_start=tm,
            tau_end=tp,
            kappa=kappa,
            cost=float(terms.sum()),
            cost_energy=float(terms[0]),
            cost_kinetic=float(terms[1]),
            cost_time=float(terms[2]),
            violations=violations,
            active=active,
            passage_errors=perr,
        )

    def solve(
        self,
        start: Sequence[float],
        goal: Sequence[float],
        passages: Sequence[Sequence[float]] | np.ndarray = (),
        passage_indices: Sequence[int] = (),
        x0: tuple[np.ndarray | None, np.ndarray] | None = None,
        start_velocity: Sequence[float] = (0.0, 0.0),
    ) -> IpoptResult:
        """Solve one move.

        Parameters
        ----------
        start, goal : (2,) m
            EE positions; rest at the goal, ``start_velocity`` (m/s) at the start.
        passages : (P, 2) m
            Passage points, ``P = n_passages``.
        passage_indices : sequence of int
            Their samples ``k_l``; empty: by arc length (SPEC §4).
        x0 : (h, v), optional
            Initial guess, ``h`` (N,) s (``None`` for energy-only) and ``v`` (N, 2) m/s²;
            default :meth:`initial_guess`.
        """
        par, idx, pts = self._parameters(start, goal, passages, passage_indices, start_velocity)
        if x0 is None:
            x0 = self.initial_guess(start, goal, pts, idx, start_velocity)
        z0 = np.clip(self._pack(*x0), self._lbx, self._ubx)
        started, cpu = time.perf_counter(), time.process_time()
        with single_thread_blas(self._blas):
            sol = self._solver(
                x0=z0, p=par, lbx=self._lbx, ubx=self._ubx, lbg=self._lbg, ubg=self._ubg
            )
        seconds, cpu = time.perf_counter() - started, time.process_time() - cpu
        stats = dict(self._solver.stats())
        z = np.asarray(sol["x"], dtype=float).ravel()
        ev = self._evaluate(z, par, idx, pts, np.asarray(goal, dtype=float))
        return IpoptResult(
            success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "unknown")),
            evaluation=ev,
            iterations=int(stats.get("iter_count", -1)),
            seconds=seconds,
            cpu_seconds=cpu,
            stats={k: stats[k] for k in ("return_status", "iter_count", "t_wall_total") if k in stats},
        )

    def solve_problem(
        self, problem: PlanningProblem, x0: tuple[np.ndarray | None, np.ndarray] | None = None
    ) -> IpoptResult:
        """Solve a :class:`~pkmpipe.ocp.problem.PlanningProblem` of this planner's structure."""
        if problem.config != self.config:
            raise ConfigError("the problem's configuration differs from the planner's")
        if len(problem.passages) != self.n_passages or problem.energy_only != self.energy_only:
            raise ConfigError(
                f"problem with {len(problem.passages)} passages, energy_only = "
                f"{problem.energy_only}; the planner was built for {self.n_passages} passages, "
                f"energy_only = {self.energy_only}"
            )
        return self.solve(
            problem.start,
            problem.goal,
            problem.passages,
            problem.passage_indices,
            x0=x0,
            start_velocity=problem.start_velocity,
        )


def _violations(
    config: Config,
    energy_only: bool,
    h: np.ndarray,
    v: np.ndarray,
    X: np.ndarray,
    Xd: np.ndarray,
    tau_m: np.ndarray,
    tau_p: np.ndarray,
    kappa: np.ndarray,
    goal: np.ndarray,
    idx: tuple[int, ...],
    pts: np.ndarray,
) -> tuple[dict[str, float], dict[str, int], np.ndarray]:
    """Worst scaled violation and active count per constraint kind (numpy)."""
    lim, ws = config.limits, config.workspace
    viol: dict[str, float] = {}
    act: dict[str, int] = {}

    def record(kind: str, slack: np.ndarray) -> None:
        # slack: scaled distance to the bound, negative where violated
        slack = np.asarray(slack, dtype=float).ravel()
        viol[kind] = float(max(0.0, -slack.min())) if slack.size else 0.0
        act[kind] = int(np.sum(slack <= ACTIVE_TOL))

    if energy_only:
        record("period", np.zeros(0))
    else:
        record("period", np.concatenate([(h - lim.h_min) / lim.h_min, (lim.h_max - h) / lim.h_max]))
    act["h_max"] = int(np.sum(h >= lim.h_max * (1.0 - ACTIVE_TOL))) if not energy_only else 0
    act["h_min"] = int(np.sum(h <= lim.h_min * (1.0 + ACTIVE_TOL))) if not energy_only else 0
    record("acceleration", (lim.a_max - np.abs(v)) / lim.a_max)
    fin = np.concatenate([np.abs(X[-1] - goal), np.abs(Xd[-1]) / lim.v_max])
    viol["final_state"] = float(fin.max())
    act["final_state"] = 4
    tau = np.concatenate([tau_m, tau_p])
    tmax, tmin = np.asarray(lim.tau_max), np.asarray(lim.tau_min)
    record("force", np.concatenate([(tmax - tau) / np.abs(tmax), (tau - tmin) / np.abs(tmin)]))
    lo = np.array([ws.x_min, ws.y_min])
    hi = np.array([ws.x_max, ws.y_max])
    width = hi - lo
    record("workspace", np.concatenate([(X - lo) / width, (hi - X) / width]))
    record("velocity", (lim.v_max - np.abs(Xd)) / lim.v_max)
    cond = [(lim.kappa_max - kappa) / lim.kappa_max]
    if lim.kappa_min > 0.0:
        cond.append((kappa - lim.kappa_min) / lim.kappa_min)
    record("conditioning", np.concatenate(cond))
    if energy_only:
        record("travel_time", np.zeros(0))
    else:
        record("travel_time", np.array([(lim.T_max - h.sum()) / lim.T_max]))
    perr = np.hypot(*(X[list(idx)] - pts).T) if len(idx) else np.zeros(0)
    scale = lim.tol_pass if lim.tol_pass > 0.0 else 1.0
    record("passage", (lim.tol_pass - perr) / scale)
    return viol, act, perr
