"""Reference solver: the optimal control problem of SPEC §4 transcribed in CasADi, solved by IPOPT.

This is an *independent* transcription, written from SPEC §1-4 and sharing no code with
pkmpipe's OCP: it exists to check and benchmark the ALD solver. The paper's machine (biglide)
is written again here from SPEC §1-2; any other machine provides its own CasADi expressions of
the inverse dynamics and the condition number (:func:`machine_expressions`).

Transcription (SPEC §4, ``exact`` integration of the decoupled system ``Ẍ = v``):

- variables ``h`` (N,) in s and ``v`` (N, d) (``h`` is dropped, frozen at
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

import functools
import itertools
import math
import operator
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError
from pkmpipe.machine.biglide import Biglide
from pkmpipe.ocp.problem import PlanningProblem, arc_length_indices
from pkmpipe.threads import openblas_thread_controls, single_thread_blas

Point = tuple[float, ...]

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
    v : (N, d) array
    X, Xd : (N+1, d) arrays, the poses and their rates
    tau_start, tau_end : (N, n_act) arrays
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
    passage_errors : (P,) array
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


def machine_expressions(config: Config) -> tuple[Any, Any, Any]:
    """``(forces, kappa, signed)``: ``forces(ca, X, Xd, v)`` the actuator forces (a sequence of
    ``n_act`` SX scalars) of the decoupling law (eq. 6 with ``Ẍ = v``) for the pose ``X``, rates
    ``Xd`` and control ``v`` (sequences of ``d`` SX scalars); ``kappa(ca, X)`` the condition
    number; ``signed(ca, X)`` the signed ``1/kappa`` of a machine that distinguishes its assembly
    modes (``None`` otherwise). The biglide's are written again here from SPEC; the other
    machines' come from their own independent CasADi writing (:mod:`pkmpipe.reference.five_bar`,
    :mod:`pkmpipe.reference.stewart`)."""
    machine = config.machine
    if isinstance(machine, Biglide):
        return (
            lambda ca, X, Xd, A: _actuator_forces(ca, machine, X, Xd, A),
            lambda ca, X: _condition_number(ca, machine, X[0]),
            None,
        )
    if machine.kind == "five_bar":
        from pkmpipe.reference import five_bar

        return (
            lambda ca, X, Xd, A: five_bar.actuator_forces(machine, list(X), list(Xd), list(A)),
            lambda ca, X: five_bar.condition_number(machine, list(X)),
            lambda ca, X: five_bar.inverse_condition_number(machine, list(X)),
        )
    if machine.kind == "stewart":
        from pkmpipe.reference.stewart import stewart_function

        fn = stewart_function(machine)  # type: ignore[arg-type]

        def forces(ca: Any, X: Any, Xd: Any, A: Any) -> Any:
            tau = fn(ca.vertcat(*X), ca.vertcat(*Xd), ca.vertcat(*A))[0]
            return [tau[i] for i in range(machine.n_act)]

        return forces, lambda ca, X: fn(ca.vertcat(*X), ca.SX.zeros(6), ca.SX.zeros(6))[2], None
    raise ConfigError(
        f"machine.kind = {machine.kind} has no CasADi expressions: no IPOPT reference for it"
    )


def _actuator_forces(ca: Any, m: Biglide, X: Any, Xd: Any, A: Any) -> tuple[Any, Any]:
    """SPEC eq. (6) for one state ``(X, Ẋ)`` and acceleration ``Ẍ = A`` (SX 2-lists), in N."""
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


def _condition_number(ca: Any, m: Biglide, x: Any) -> Any:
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
        if m.decoupled_contact:
            raise ConfigError(
                f"machine.C_dec = {list(getattr(m, 'C_dec', ()))} with a contact force: the "
                "reference transcription integrates Ẍ = v exactly and needs C_dec f_c = 0"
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
        self._blas = openblas_thread_controls()
        #: Wall-clock seconds spent building the NLP and IPOPT's solver object.
        self.build_seconds = time.perf_counter() - started

    @property
    def N(self) -> int:
        return self.config.problem.N

    # --- construction ---------------------------------------------------------------------

    def _build(self, ca: Any) -> None:
        cfg = self.config
        lim, ws, cost = cfg.limits, cfg.workspace, cfg.cost
        machine = cfg.machine
        d, n_act = machine.n_dof, machine.n_act
        forces, condition, signed = machine_expressions(cfg)
        vmax = lim.velocity_limits(machine)
        N, P = self.N, self.n_passages
        nh = 0 if self.energy_only else N
        w = ca.SX.sym("w", nh + d * N)
        par = ca.SX.sym("par", 3 * d + d * P + P * (N + 1))
        if self.energy_only:
            h = [lim.T_max / N] * N
        else:
            h = [w[k] for k in range(N)]
        v = [tuple(w[nh + d * k + i] for i in range(d)) for k in range(N)]
        start = tuple(par[i] for i in range(d))
        xd0 = tuple(par[d + i] for i in range(d))
        goal = tuple(par[2 * d + i] for i in range(d))
        pts = [tuple(par[3 * d + d * l + i] for i in range(d)) for l in range(P)]
        sel0 = 3 * d + d * P

        # exact integration of X'' = v over each period
        X = [start]
        Xd = [xd0]
        for k in range(N):
            Xk, Xdk, vk, hk = X[k], Xd[k], v[k], h[k]
            X.append(tuple(Xk[i] + hk * Xdk[i] + 0.5 * hk**2 * vk[i] for i in range(d)))
            Xd.append(tuple(Xdk[i] + hk * vk[i] for i in range(d)))
        tau_m = [tuple(forces(ca, X[k], Xd[k], v[k])) for k in range(N)]
        tau_p = [tuple(forces(ca, X[k + 1], Xd[k + 1], v[k])) for k in range(N)]
        kappa = [condition(ca, X[k]) for k in range(N + 1)]
        inverse = None if signed is None else [signed(ca, X[k]) for k in range(N + 1)]

        def total(terms: Sequence[Any]) -> Any:
            return functools.reduce(operator.add, terms)

        def e(tau: Sequence[Any]) -> Any:
            return total([(tau[i] / lim.tau_max[i]) ** 2 for i in range(n_act)])

        w_t = 0.0 if self.energy_only else cost.w_t
        uniform = all(c == vmax[0] for c in vmax)
        energy = 0
        kinetic = 0
        for k in range(N):
            hk, xd, a = h[k], Xd[k], v[k]
            if cost.quadrature == "left":
                energy += hk * e(tau_m[k])
                if uniform:
                    kinetic += hk * total([xd[i] ** 2 for i in range(d)]) / vmax[0] ** 2
                else:
                    kinetic += hk * total([xd[i] ** 2 / vmax[i] ** 2 for i in range(d)])
            else:
                energy += 0.5 * hk * (e(tau_m[k]) + e(tau_p[k]))
                # ∫_0^h (Ẋ + t v)² dt = Ẋ² h + Ẋ v h² + v² h³ / 3, per axis
                if uniform:
                    kinetic += (
                        total([xd[i] ** 2 for i in range(d)]) * hk
                        + total([xd[i] * a[i] for i in range(d)]) * hk**2
                        + total([a[i] ** 2 for i in range(d)]) * hk**3 / 3
                    ) / vmax[0] ** 2
                else:
                    kinetic += total(
                        [
                            (xd[i] ** 2 * hk + xd[i] * a[i] * hk**2 + a[i] ** 2 * hk**3 / 3)
                            / vmax[i] ** 2
                            for i in range(d)
                        ]
                    )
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

        for i in range(d):
            add(X[N][i] - goal[i], 0.0, 0.0)
        for i in range(d):
            add(Xd[N][i] / vmax[i], 0.0, 0.0)
        ts = [max(abs(lim.tau_min[i]), abs(lim.tau_max[i])) for i in range(n_act)]
        for tau in (*tau_m, *tau_p):
            for i in range(n_act):
                add(tau[i] / ts[i], lim.tau_min[i] / ts[i], lim.tau_max[i] / ts[i])
        widths = [hi - lo for lo, hi in zip(ws.lower, ws.upper, strict=True)]
        # X_0 and Ẋ_0 are data and X_N, Ẋ_N are fixed: bound the interior samples
        for k in range(1, N):
            for i in range(d):
                add((X[k][i] - ws.lower[i]) / widths[i], 0.0, 1.0)
            for i in range(d):
                add(Xd[k][i] / vmax[i], -1.0, 1.0)
        for k in range(1, N + 1):
            if inverse is None:
                add(kappa[k] / lim.kappa_max, lim.kappa_min / lim.kappa_max, 1.0)
            else:  # kappa <= kappa_max in the chosen assembly mode: s kappa_max >= 1
                top = lim.kappa_max / lim.kappa_min if lim.kappa_min > 0.0 else math.inf
                add(inverse[k] * lim.kappa_max, 1.0, top)
        if not self.energy_only:
            add(time_total / lim.T_max, -math.inf, 1.0)
        for l in range(P):
            sel = [par[sel0 + l * (N + 1) + k] for k in range(N + 1)]
            Xl = [
                sum((sel[k] * X[k][i] for k in range(1, N + 1)), sel[0] * X[0][i]) for i in range(d)
            ]
            if lim.tol_pass > 0.0:
                dist2 = total([(Xl[i] - pts[l][i]) ** 2 for i in range(d)])
                add(dist2 / lim.tol_pass**2, -math.inf, 1.0)
            else:
                for i in range(d):
                    add(Xl[i] - pts[l][i], 0.0, 0.0)

        self._lbg = np.array(lbg)
        self._ubg = np.array(ubg)
        amax = list(lim.acceleration_limits(machine))
        lbx = [lim.h_min] * nh + [-a for a in amax] * N
        ubx = [lim.h_max] * nh + amax * N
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
                ca.vertcat(*(inverse if inverse is not None else [1.0 / c for c in kappa])),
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
        start_velocity: Sequence[float] | None,
    ) -> tuple[np.ndarray, tuple[int, ...], np.ndarray]:
        N, P, d = self.N, self.n_passages, self.config.machine.n_dof
        pts = np.asarray(passages, dtype=float).reshape(-1, d)
        if len(pts) != P:
            raise ConfigError(f"{len(pts)} passages given to a planner built for n_passages = {P}")
        s = np.asarray(start, dtype=float).reshape(d)
        gl = np.asarray(goal, dtype=float).reshape(d)
        if len(passage_indices) == 0 and P > 0:
            idx = arc_length_indices(
                tuple(float(c) for c in s),
                [tuple(float(c) for c in p) for p in pts],
                tuple(float(c) for c in gl),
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
        xd0 = _rest(start_velocity, d)
        par = np.concatenate([s, xd0, gl, pts.ravel(), sel.ravel()])
        return par, idx, pts

    def _pack(self, h: np.ndarray | None, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v, dtype=float).reshape(self.N, self.config.machine.n_dof)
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
        start_velocity: Sequence[float] | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Equal periods and the minimum-norm accelerations that reach the goal at rest through
        the passage points; the travel time ``1.6 × polyline length / v_max`` (the minimum-norm
        profile peaks near 1.5 × the mean speed; the smallest velocity limit of the axes),
        within ``[N h_min, min(T_max, N h_max)]``. Returns ``h`` (N,) in s and ``v`` (N, d)."""
        _, idx, pts = self._parameters(start, goal, passages, passage_indices, start_velocity)
        lim, N = self.config.limits, self.N
        machine = self.config.machine
        s = np.asarray(start, dtype=float)
        gl = np.asarray(goal, dtype=float)
        xd0 = _rest(start_velocity, machine.n_dof)
        if self.energy_only:
            T = lim.T_max
        else:
            poly = np.vstack([s, pts, gl])
            length = float(np.sum(np.hypot.reduce(np.diff(poly, axis=0), axis=-1)))
            vmax = min(lim.velocity_limits(machine))
            T = min(max(1.6 * length / vmax, N * lim.h_min), lim.T_max, N * lim.h_max)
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
        amax = np.asarray(lim.acceleration_limits(machine))
        v = np.clip(v, -amax, amax)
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
        start_velocity: Sequence[float] | None = None,
    ) -> Evaluation:
        """Roll out ``(h, v)`` and evaluate cost and scaled violations with this transcription.

        ``h`` (N,) in s (ignored, may be ``None``, for an energy-only planner) and ``v``
        (N, d). Use it to judge another solver's solution on equal terms.
        """
        par, idx, pts = self._parameters(start, goal, passages, passage_indices, start_velocity)
        z = self._pack(h, v)
        return self._evaluate(z, par, idx, pts, np.asarray(goal, dtype=float))

    def _evaluate(
        self,
        z: np.ndarray,
        par: np.ndarray,
        idx: tuple[int, ...],
        pts: np.ndarray,
        goal: np.ndarray,
    ) -> Evaluation:
        out = [np.asarray(o, dtype=float) for o in self._traj(z, par)]
        h, v, X, Xd, tm, tp, kappa, inverse, terms = out
        h, kappa, inverse, terms = h.ravel(), kappa.ravel(), inverse.ravel(), terms.ravel()
        violations, active, perr = _violations(
            self.config, self.energy_only, h, v, X, Xd, tm, tp, kappa, inverse, goal, idx, pts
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
        start_velocity: Sequence[float] | None = None,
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
            Initial guess, ``h`` (N,) s (``None`` for energy-only) and ``v`` (N, d);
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
            stats={
                k: stats[k] for k in ("return_status", "iter_count", "t_wall_total") if k in stats
            },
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
    inverse: np.ndarray,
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
    machine = config.machine
    amax = np.asarray(lim.acceleration_limits(machine))
    vmax = np.asarray(lim.velocity_limits(machine))
    record("acceleration", (amax - np.abs(v)) / amax)
    fin = np.concatenate([np.abs(X[-1] - goal), np.abs(Xd[-1]) / vmax])
    viol["final_state"] = float(fin.max())
    act["final_state"] = fin.size
    tau = np.concatenate([tau_m, tau_p])
    tmax, tmin = np.asarray(lim.tau_max), np.asarray(lim.tau_min)
    record("force", np.concatenate([(tmax - tau) / np.abs(tmax), (tau - tmin) / np.abs(tmin)]))
    lo = np.asarray(ws.lower)
    hi = np.asarray(ws.upper)
    width = hi - lo
    record("workspace", np.concatenate([(X - lo) / width, (hi - X) / width]))
    record("velocity", (vmax - np.abs(Xd)) / vmax)
    if isinstance(config.machine, Biglide):
        cond = [(lim.kappa_max - kappa) / lim.kappa_max]
    else:  # signed 1/kappa >= 1/kappa_max: the chosen assembly mode, conditioned
        cond = [lim.kappa_max * inverse - 1.0]
    if lim.kappa_min > 0.0:
        cond.append((kappa - lim.kappa_min) / lim.kappa_min)
    record("conditioning", np.concatenate(cond))
    if energy_only:
        record("travel_time", np.zeros(0))
    else:
        record("travel_time", np.array([(lim.T_max - h.sum()) / lim.T_max]))
    perr = np.hypot.reduce(X[list(idx)] - pts, axis=-1) if len(idx) else np.zeros(0)
    scale = lim.tol_pass if lim.tol_pass > 0.0 else 1.0
    record("passage", (lim.tol_pass - perr) / scale)
    return viol, act, perr


def _rest(velocity: Sequence[float] | None, d: int) -> np.ndarray:
    """The start velocity ``(d,)``: at rest where ``None``."""
    if velocity is None:
        return np.zeros(d)
    return np.asarray(velocity, dtype=float).reshape(d)
