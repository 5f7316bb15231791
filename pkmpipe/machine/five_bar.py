"""The planar five-bar (2-RRR) parallel machine of SPEC §12, ``machine.kind = "five_bar"``.

Architecture: two actuated base revolute joints ``A_1 = (-d/2, 0)`` and ``A_2 = (d/2, 0)``,
proximal links ``l1`` to the elbows ``C_i``, distal links ``l2`` from the elbows to the EE at
their common joint ``X = (x, y)``. Joint coordinates ``q_i`` are the proximal link angles
from the x axis (rad); actuator forces are torques (N·m).

Modes (fixed). *Working mode* "elbows outward": the elbow of leg 1 lies counter-clockwise of
the ray ``A_1 → X``, that of leg 2 clockwise of ``A_2 → X`` (for an EE in front of the base,
``y > 0``, both elbows point away from the symmetry axis). *Assembly mode*: the EE lies on
the side of the line ``C_1 C_2`` where ``det A = (X - C_1) × (X - C_2) > 0``, i.e. beyond the
elbows, away from the base.

Velocity (Gosselin–Angeles): the loop constraints ``|X - C_i(q_i)|² = l2²`` give
``A Ẋ = B q̇`` with ``A = [u_1ᵀ; u_2ᵀ]`` (distal link vectors ``u_i = X - C_i``) and
``B = diag(b_i)``, ``b_i = p_i × u_i = l1 l2 sin θ_i`` (``p_i = C_i - A_i``, ``θ_i`` the elbow
angle), so ``q̇ = J Ẋ`` with ``J = B⁻¹ A`` (rad/m). Type-1 singularities (``b_i = 0``: a leg
stretched, ``|X - A_i| = l1 + l2``, or folded, ``|X - A_i| = |l1 - l2|``) bound the reachable
region; type-2 singularities (``det A = 0``: the distal links aligned) lie inside it. In the
working mode above, the type-2 locus is a closed curve around the base that encloses a pocket
of the *other* assembly mode, so a box whose high-``kappa`` zone is interior necessarily
contains that pocket: the admissible part of such a box is where the *signed* inverse
condition number (:meth:`FiveBar.inverse_condition_number`) is at least ``1/kappa_max``.

Dynamics (Lagrange; links as uniform rods): a uniform rod of mass ``m`` and length ``l`` has
the kinetic energy ``(m/6)(|v_a|² + v_a·v_b + |v_b|²)`` of its ends' velocities, i.e. that of
``m/6`` at each end plus ``2m/3`` at its middle. Proximal link ``i`` (mass ``m1``) and the
motor rotor (``I_m`` about the joint axis, reflected through any reducer) rotate about
``A_i``; distal link ``i`` (mass ``m2``) moves between ``C_i`` and ``X``; a point mass ``m_ee``
sits at ``X``. With ``t_i = ∂C_i/∂q_i = rot90(p_i)`` and ``ζ = J̇ Ẋ`` this gives, exactly,

    M(X)        = k_J JᵀJ + k_I I + k_E Σ_i (t_i J_i + J_iᵀ t_iᵀ)
    c(X, Ẋ)     = k_J Jᵀ ζ + k_E Σ_i (t_i ζ_i - p_i q̇_i²)
    G(X)        = -g_y ( (m1 + m2)/2 Σ_i p_i,x J_iᵀ + (m_ee + m2) e_y )
    k_J = (m1 + m2) l1²/3 + I_m,   k_I = m_ee + 2 m2/3,   k_E = m2/6

(``J_i`` the i-th row of ``J``). Friction at the actuated joints and the optional task-space
contact force follow SPEC §2, in joint units (N·m, rad/s). Gravity is off by default: the
machine's plane is horizontal.

Every function runs on numpy arrays and torch tensors (autograd passes through) and
broadcasts over leading axes; shapes as in :mod:`pkmpipe.machine.base`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pkmpipe.config import Pair, _finite, _finite_pair, _nonnegative, _positive
from pkmpipe.exceptions import ConfigError, KinematicsError
from pkmpipe.machine._array import constant, namespace, stack_last
from pkmpipe.machine.base import Machine

#: Working mode "elbows outward": ``σ_i = +1`` puts elbow ``i`` counter-clockwise of the ray
#: ``A_i → X``, ``-1`` clockwise. In this mode ``σ_i b_i < 0`` (``b_i = p_i × u_i``).
WORKING_MODE = (1.0, -1.0)


def _cross(a: Any, b: Any) -> Any:
    """z-component of ``a × b`` for planar vectors ``(..., 2)``."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _rot90(xp: Any, a: Any) -> Any:
    """``a`` turned by +90°: ``(-a_y, a_x)``."""
    return stack_last(xp, [-a[..., 1], a[..., 0]])


def _sqrt_nonneg(xp: Any, v: Any) -> Any:
    """``sqrt(max(v, 0))``: round-off may push an exact zero slightly negative."""
    if xp is np:
        return np.sqrt(np.maximum(v, 0.0))
    return xp.sqrt(xp.clamp(v, min=0.0))


@dataclass(frozen=True)
class Geometry:
    """Per-leg vectors of one pose (leg axis second to last): ``p`` proximal ``C_i - A_i``,
    ``u`` distal ``X - C_i``, both ``(..., 2, 2)`` in m; ``b = p × u`` ``(..., 2)`` in m²."""

    p: Any
    u: Any
    b: Any


@dataclass(frozen=True)
class FiveBar(Machine):
    """Planar five-bar: geometry (m), masses (kg), rotor inertia (kg·m²), gravity (m/s²),
    joint friction (N·m·s/rad, N·m, rad/s) and task-space contact (N·s/m, N, m/s).

    Defaults: :data:`FIVE_BAR_DEFAULTS` ``["machine"]`` (the design documented there).
    """

    kind: ClassVar[str] = "five_bar"
    task_names: ClassVar[tuple[str, ...]] = ("x", "y")
    velocity_names: ClassVar[tuple[str, ...]] = ("xd", "yd")
    task_units: ClassVar[tuple[str, ...]] = ("m", "m")
    joint_names: ClassVar[tuple[str, ...]] = ("q1", "q2")
    joint_units: ClassVar[tuple[str, ...]] = ("rad", "rad")
    actuator_names: ClassVar[tuple[str, ...]] = ("tau1", "tau2")
    actuator_units: ClassVar[tuple[str, ...]] = ("N·m", "N·m")

    d: float = 0.2
    l1: float = 0.8
    l2: float = 0.8
    m1: float = 10.0
    m2: float = 6.0
    m_ee: float = 20.0
    I_m: float = 0.2
    g_y: float = 0.0
    F_v: float = 2.0
    F_c: float = 0.5
    eps_f: float = 0.005
    C_v: Pair = (0.0, 0.0)
    C_d: Pair = (0.0, 0.0)
    C_dec: Pair = (0.0, 0.0)
    eps_c: float = 0.005

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first parameter that is not allowed."""
        _positive(self, "machine", ("d", "l1", "l2", "eps_f", "eps_c"))
        _nonnegative(self, "machine", ("m1", "m2", "m_ee", "I_m", "F_v", "F_c"))
        _finite(self, "machine", ("g_y",))
        for name in ("C_v", "C_d", "C_dec"):
            _finite_pair(self, "machine", name)
        if self.d >= 2.0 * (self.l1 + self.l2):
            raise ConfigError(
                f"machine.d = {self.d} must be below 2 (l1 + l2) = {2.0 * (self.l1 + self.l2)}: "
                "the legs could not meet"
            )
        if self.m_ee + 2.0 * self.m2 / 3.0 <= 0.0:
            raise ConfigError(
                f"machine.m_ee = {self.m_ee} and machine.m2 = {self.m2}: the EE must carry "
                "some mass (m_ee + 2 m2/3 > 0), else M(X) is singular"
            )

    # --- geometry -----------------------------------------------------------------------------

    @property
    def base_points(self) -> np.ndarray:
        """``A_i``, shape ``(2, 2)`` (m), one row per leg."""
        return np.array([[-0.5 * self.d, 0.0], [0.5 * self.d, 0.0]])

    @functools.cached_property
    def has_contact(self) -> bool:
        """True where the task-space contact force is not identically zero (asked on every
        dynamics call: computed once)."""
        return any(c != 0.0 for c in (*self.C_v, *self.C_d))

    def _legs(self, X: Any) -> tuple[Any, Any]:
        """``r_i = X - A_i`` ``(..., 2, 2)`` and ``|r_i|²`` ``(..., 2)``."""
        xp = namespace(X)
        r = X[..., None, :] - constant(xp, self.base_points, X)
        return r, (r * r).sum(-1)

    def geometry(self, X: Any) -> Geometry:
        """Elbows by the IK in the working mode, algebraically (no trigonometry): the elbow lies
        at distance ``a = (ρ² + l1² - l2²)/(2ρ)`` along ``r_i = X - A_i`` and ``σ_i h`` across it,
        ``h = sqrt(l1² - a²)``, clipped at zero: a pose out of reach gets the stretched or
        folded leg of the reach boundary (check :meth:`reach_margin` first)."""
        xp = namespace(X)
        r, rho2 = self._legs(X)
        rho = xp.sqrt(rho2)
        a = (rho2 + (self.l1**2 - self.l2**2)) / (2.0 * rho)
        h = _sqrt_nonneg(xp, self.l1**2 - a * a)
        e = r / rho[..., None]
        sigma = constant(xp, WORKING_MODE, X)
        p = a[..., None] * e + (sigma * h)[..., None] * _rot90(xp, e)
        u = r - p
        return Geometry(p=p, u=u, b=_cross(p, u))

    def elbows(self, X: Any) -> Any:
        """Elbow positions ``C_i`` ``(..., 2, 2)`` (m), one row per leg (for drawing the machine)."""
        xp = namespace(X)
        return self.geometry(X).p + constant(xp, self.base_points, X)

    def reach_margin(self, X: Any) -> Any:
        """``min_i min(l1 + l2 - |X - A_i|, |X - A_i| - |l1 - l2|)`` (m), shape ``X.shape[:-1]``:
        ``> 0`` inside the reachable region, ``0`` on a type-1 singularity (a leg stretched or
        folded), ``< 0`` out of reach."""
        xp = namespace(X)
        _, rho2 = self._legs(X)
        rho = xp.sqrt(rho2)
        m = xp.minimum((self.l1 + self.l2) - rho, rho - abs(self.l1 - self.l2))
        return m.min(-1) if xp is np else m.amin(-1)

    def _check_reach(self, X: Any) -> None:
        margin = np.asarray(self.reach_margin(X))
        if np.any(~(margin >= 0.0)):
            flat = np.where(np.isnan(margin), -np.inf, margin).reshape(-1)
            k = int(np.argmin(flat))
            x, y = np.asarray(X, dtype=float).reshape(-1, 2)[k]
            rho = np.hypot(x - self.base_points[:, 0], y - self.base_points[:, 1])
            raise KinematicsError(
                f"pose X = ({x:.4f}, {y:.4f}) m is out of the five-bar's reach: its distances "
                f"to the base joints, {rho[0]:.4f} m and {rho[1]:.4f} m, must lie in "
                f"[|l1 - l2|, l1 + l2] = [{abs(self.l1 - self.l2):.4f}, {self.l1 + self.l2:.4f}] m"
            )

    # --- kinematics ---------------------------------------------------------------------------

    def inverse_kinematics(self, X: Any) -> Any:
        """Proximal angles ``q`` (rad), ``(..., 2)``, in the working mode. Branch cuts below the
        base joints: ``q_1 ∈ [0, 2π)``, ``q_2 ∈ (-π, π]`` (mirror images of each other); use
        ``numpy.unwrap`` along a path that passes behind the base. Raises
        :class:`KinematicsError` (numpy input) for a pose out of reach."""
        xp = namespace(X)
        if xp is np:
            X = np.asarray(X, dtype=float)
            self._check_reach(X)
        if xp is np:
            with np.errstate(divide="ignore", invalid="ignore"):
                p = self.geometry(X).p
        else:
            p = self.geometry(X).p
        if xp is np and not np.all(np.isfinite(p)):
            x, y = X.reshape(-1, 2)[int(np.argmax(~np.isfinite(p).reshape(-1, 4).all(-1)))]
            raise KinematicsError(
                f"pose X = ({x:.4f}, {y:.4f}) m is a base joint: with l1 = l2 the leg folds onto "
                "it and its angle is undetermined"
            )
        q = xp.atan2(p[..., 1], p[..., 0])
        two_pi = 2.0 * math.pi
        return stack_last(xp, [xp.remainder(q[..., 0], two_pi), q[..., 1]])

    def forward_kinematics(self, q: Any) -> np.ndarray:
        """EE position ``X`` (m), ``(..., 2)``, of proximal angles ``q`` (rad), numpy.

        Closed form: the distal circles about the elbows meet at ``m ± h n`` (``m`` the elbows'
        midpoint, ``n`` the unit normal of ``C_1 C_2``, ``h = sqrt(l2² - |C_1 C_2|²/4)``); the
        assembly mode ``det A > 0`` is the ``+`` point. Raises :class:`KinematicsError` where
        the circles do not meet or the legs come out in the other working mode."""
        q = np.asarray(q, dtype=float)
        A = self.base_points
        P = self.l1 * np.stack([np.cos(q), np.sin(q)], axis=-1)  # (..., 2, 2)
        C = A + P
        e = C[..., 1, :] - C[..., 0, :]
        L = np.hypot(e[..., 0], e[..., 1])
        h2 = self.l2**2 - 0.25 * L**2
        bad = ~(h2 >= 0.0) | ~(L > 0.0)
        if np.any(bad):
            k = int(np.argmax(bad.reshape(-1)))
            raise KinematicsError(
                f"no EE position for q = {q.reshape(-1, 2)[k]} rad: the elbows are "
                f"{L.reshape(-1)[k]:.4f} m apart, which must lie in (0, 2 l2] = (0, {2 * self.l2}] m"
            )
        n = _rot90(np, e) / L[..., None]
        X = 0.5 * (C[..., 0, :] + C[..., 1, :]) + np.sqrt(h2)[..., None] * n
        b = _cross(P, X[..., None, :] - C)
        wrong = np.any(np.asarray(WORKING_MODE) * b >= 0.0, axis=-1)
        if np.any(wrong):
            k = int(np.argmax(wrong.reshape(-1)))
            raise KinematicsError(
                f"q = {q.reshape(-1, 2)[k]} rad puts a leg out of the working mode "
                "(elbows outward) or on a type-1 singularity"
            )
        return X

    def jacobian(self, X: Any) -> Any:
        """``J = B⁻¹ A`` (rad/m), ``(..., 2, 2)``: row ``i`` is ``u_iᵀ / b_i``."""
        g = self.geometry(X)
        return g.u / g.b[..., None]

    def _jacobian_rate(self, g: Geometry, J: Any, Xd: Any) -> tuple[Any, Any, Any]:
        """``q̇`` ``(..., 2)``, ``J̇`` ``(..., 2, 2)`` and ``ζ = J̇ Ẋ`` ``(..., 2)`` along ``Ẋ``.

        ``u̇_i = w_i = Ẋ - t_i q̇_i`` and ``ḃ_i = p_i × w_i - (p_i·u_i) q̇_i``, so
        ``J̇_i = w_iᵀ/b_i - u_iᵀ ḃ_i/b_i²`` and ``ζ_i = (|w_i|² + (p_i·u_i) q̇_i²)/b_i``."""
        xp = namespace(J, Xd)
        qd = (J @ Xd[..., None])[..., 0]
        w = Xd[..., None, :] - _rot90(xp, g.p) * qd[..., None]
        pu = (g.p * g.u).sum(-1)
        bd = _cross(g.p, w) - pu * qd
        Jd = (w - g.u * (bd / g.b)[..., None]) / g.b[..., None]
        zeta = ((w * w).sum(-1) + pu * qd * qd) / g.b
        return qd, Jd, zeta

    def jacobian_derivative(self, X: Any, Xd: Any) -> Any:
        """``J̇ = Σ_k (∂J/∂X_k) Ẋ_k`` (rad/m/s), ``(..., 2, 2)``."""
        g = self.geometry(X)
        J = g.u / g.b[..., None]
        return self._jacobian_rate(g, J, Xd)[1]

    @staticmethod
    def _singular_values_sq(xp: Any, J: Any) -> tuple[Any, Any, Any]:
        """``‖J‖_F²``, ``det J`` and ``sqrt(‖J‖_F⁴ - 4 det²)`` of 2×2 matrices: the squared
        singular values are ``(F ± disc)/2``."""
        F = (J * J).sum((-2, -1))
        det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
        return F, det, _sqrt_nonneg(xp, F * F - 4.0 * det * det)

    def condition_number(self, X: Any) -> Any:
        """``kappa = sigma_max / sigma_min = (F + disc) / (2 |det J|)`` of ``J``, ``(...)``;
        infinite at a type-2 singularity, unbounded toward a type-1 one."""
        xp = namespace(X)
        F, det, disc = self._singular_values_sq(xp, self.jacobian(X))
        return (F + disc) / (2.0 * xp.abs(det))

    def inverse_condition_number(self, X: Any) -> Any:
        """Signed ``1/kappa``, ``(...)``: ``+1/kappa`` in the chosen assembly mode, ``-1/kappa``
        in the other; it passes through zero, continuously, at the type-2 singularity between
        them (``= σ_1 σ_2 · 2 det J / (F + disc)``, since ``sign(b_1 b_2) = σ_1 σ_2``)."""
        xp = namespace(X)
        F, det, disc = self._singular_values_sq(xp, self.jacobian(X))
        return (WORKING_MODE[0] * WORKING_MODE[1]) * 2.0 * det / (F + disc)

    def type1_margin(self, X: Any) -> Any:
        """``min_i |sin θ_i|`` (elbow angles), ``(...)``: zero where a leg is stretched or folded."""
        xp = namespace(X)
        s = -constant(xp, WORKING_MODE, X) * self.geometry(X).b / (self.l1 * self.l2)
        return s.min(-1) if xp is np else s.amin(-1)

    def type2_margin(self, X: Any) -> Any:
        """``det A / l2² = sin`` of the angle from distal link 1 to distal link 2, ``(...)``:
        positive in the chosen assembly mode, zero where the distal links are aligned."""
        u = self.geometry(X).u
        return _cross(u[..., 0, :], u[..., 1, :]) / self.l2**2

    def locate_singularity(self, start: Any, end: Any, kind: str = "type2") -> np.ndarray:
        """The point (m), ``(2,)``, where the segment ``start → end`` meets a singularity:
        ``"type2"`` where :meth:`type2_margin` changes sign, ``"type1"`` where
        :meth:`reach_margin` does (the reach boundary). Brent's method to ``1e-12`` of the
        segment; raises ``ValueError`` if the margin has the same sign at both ends."""
        from scipy.optimize import brentq

        a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
        margins = {"type1": self.reach_margin, "type2": self.type2_margin}
        if kind not in margins:
            raise ValueError(f"kind = {kind!r} is not allowed; allowed: type1, type2")
        f = margins[kind]

        def along(t: float) -> float:
            return float(f(a + t * (b - a)))

        fa, fb = along(0.0), along(1.0)
        if not fa * fb < 0.0:
            raise ValueError(
                f"the {kind} margin does not change sign between {a} and {b} ({fa:.3g}, {fb:.3g})"
            )
        t = brentq(along, 0.0, 1.0, xtol=1e-12, rtol=4 * np.finfo(float).eps)
        return a + t * (b - a)

    # --- dynamics -----------------------------------------------------------------------------

    @property
    def inertia_constants(self) -> tuple[float, float, float]:
        """``(k_J, k_I, k_E)`` of the module docstring: kg·m², kg, kg."""
        k_J = (self.m1 + self.m2) * self.l1**2 / 3.0 + self.I_m
        return k_J, self.m_ee + 2.0 * self.m2 / 3.0, self.m2 / 6.0

    def mass_matrix(self, X: Any) -> Any:
        """``M = k_J JᵀJ + k_I I + k_E Σ_i (t_i J_i + J_iᵀ t_iᵀ)`` (kg), ``(..., 2, 2)``."""
        xp = namespace(X)
        g = self.geometry(X)
        J = g.u / g.b[..., None]
        k_J, k_I, k_E = self.inertia_constants
        E = (_rot90(xp, g.p)[..., :, :, None] * J[..., :, None, :]).sum(-3)  # Σ_i t_i J_i
        eye = constant(xp, np.eye(self.n_dof), X)
        return k_J * (J.mT @ J) + k_I * eye + k_E * (E + E.mT)

    def coriolis(self, X: Any, Xd: Any) -> Any:
        """``c = k_J Jᵀ ζ + k_E Σ_i (t_i ζ_i - p_i q̇_i²)`` (N), ``(..., 2)``."""
        xp = namespace(X, Xd)
        g = self.geometry(X)
        J = g.u / g.b[..., None]
        qd, _, zeta = self._jacobian_rate(g, J, Xd)
        k_J, _, k_E = self.inertia_constants
        elbow = _rot90(xp, g.p) * zeta[..., None] - g.p * (qd * qd)[..., None]
        return k_J * (J.mT @ zeta[..., None])[..., 0] + k_E * elbow.sum(-2)

    def _gravity(self, xp: Any, g: Geometry, J: Any) -> Any:
        lever = 0.5 * (self.m1 + self.m2) * (J.mT @ g.p[..., :, 0, None])[..., 0]
        ey = constant(xp, [0.0, self.m_ee + self.m2], J)
        return -self.g_y * (lever + ey)

    def gravity(self, X: Any) -> Any:
        """``G = ∂V/∂X`` (N), ``(..., 2)``; zero for ``g_y = 0`` (horizontal plane)."""
        xp = namespace(X)
        g = self.geometry(X)
        return self._gravity(xp, g, g.u / g.b[..., None])

    def joint_friction(self, qd: Any) -> Any:
        """``F_v q̇ + F_c (2/π) atan(q̇/eps_f)`` (N·m), shape ``qd.shape``."""
        xp = namespace(qd)
        return self.F_v * qd + self.F_c * (2.0 / math.pi) * xp.arctan(qd / self.eps_f)

    def task_contact_force(self, Xd: Any) -> Any:
        """``C_v Ẋ + C_d (2/π) atan(Ẋ/eps_c)`` (N), ``(..., 2)``; zero unless configured."""
        xp = namespace(Xd)
        if not self.has_contact:
            return 0.0 * Xd
        Cv, Cd = constant(xp, self.C_v, Xd), constant(xp, self.C_d, Xd)
        return Cv * Xd + Cd * (2.0 / math.pi) * xp.arctan(Xd / self.eps_c)

    def decoupled_acceleration(self, Xd: Any, v: Any) -> Any:
        """``Ẍ = v - C_dec f_c(Ẋ)`` (m/s², eq. 19)."""
        if not self.has_contact or all(c == 0.0 for c in self.C_dec):
            return v
        xp = namespace(Xd, v)
        return v - constant(xp, self.C_dec, Xd) * self.task_contact_force(Xd)

    def inverse_dynamics(self, X: Any, Xd: Any, Xdd: Any) -> Any:
        """``tau = J^{-T}(M Ẍ + c + G + f_c) + tau_f(J Ẋ)`` (N·m), ``(..., 2)``, in one pass.

        The IK geometry is computed once; ``M Ẍ + c = k_J Jᵀ q̈ + k_I Ẍ + k_E Σ_i (t_i q̈_i -
        p_i q̇_i² + J_iᵀ (t_i·Ẍ))`` with ``q̈ = J Ẍ + ζ``; ``J^{-T} F = B A^{-T} F`` by the
        2×2 inverse of ``Aᵀ``. Equals the composition in :class:`Machine` (tests)."""
        xp = namespace(X, Xd, Xdd)
        g = self.geometry(X)
        J = g.u / g.b[..., None]
        qd, _, zeta = self._jacobian_rate(g, J, Xd)
        qdd = (J @ Xdd[..., None])[..., 0] + zeta
        k_J, k_I, k_E = self.inertia_constants
        t = _rot90(xp, g.p)
        tX = (t * Xdd[..., None, :]).sum(-1)
        legs = t * qdd[..., None] - g.p * (qd * qd)[..., None] + J * tX[..., None]
        F = k_J * (J.mT @ qdd[..., None])[..., 0] + k_I * Xdd + k_E * legs.sum(-2)
        if self.g_y != 0.0:
            F = F + self._gravity(xp, g, J)
        if self.has_contact:
            F = F + self.task_contact_force(Xd)
        u1, u2 = g.u[..., 0, :], g.u[..., 1, :]
        det = _cross(u1, u2)
        lam1 = (u2[..., 1] * F[..., 0] - u2[..., 0] * F[..., 1]) / det
        lam2 = (u1[..., 0] * F[..., 1] - u1[..., 1] * F[..., 0]) / det
        return g.b * stack_last(xp, [lam1, lam2]) + self.joint_friction(qd)


# --- the design ---------------------------------------------------------------------------------

#: The five-bar design of ``machine.kind = "five_bar"`` and the configuration defaults it
#: implies, keyed by configuration section. A design documented here, not a published
#: machine's numbers: the architecture of ETS Montréal's DexTAR (Campos, Bourbonnais, Bonev,
#: Bigras, "Development of a five-bar parallel robot with large workspace", ASME IDETC 2010),
#: equal proximal and distal links, so that no hole opens around the base joints; links in
#: stacked planes (assumed), so that the legs may cross and the EE may pass behind the base;
#: at the scale of the paper's machine (a box 1.6 m wide, as the paper's). Choices:
#:
#: - ``d = 0.2``, ``l1 = l2 = 0.8`` m; box ``x ∈ [-0.8, 0.8]``, ``y ∈ [-0.3, 0.9]`` m around the
#:   base: reachable everywhere (the outer reach boundary is at least 0.33 m away; the folded
#:   poses at the base joints themselves are its only type-1 points), and the type-2 locus,
#:   with its pocket of the other assembly mode, lies inside it, about the base. The
#:   conditioning limit ``kappa_max = 8`` (1/kappa >= 0.125) cuts out a zone around them that
#:   is interior to the box (about 16% of its area, away from its edges), so moves from one
#:   side of the base to the other must be routed around it (``bench/five_bar_design.py``
#:   prints the shares). Why 8 and not 10: two admissible poses one period apart (per axis at
#:   most ``v_max h_max = 0.21`` m, so at most 0.30 m) must never straddle the singular
#:   pocket, so that the conditioning constraint at the samples keeps the path in one
#:   assembly mode; the shortest chord between admissible poses that crosses it measured
#:   0.33 m with 8, 0.28 m with 10 (the tests check the 0.30 m bound).
#: - masses of a machine-tool five-bar of that size: proximal links 10 kg, distal 6 kg
#:   (uniform rods), EE (spindle and tool holder) 20 kg, rotor 0.2 kg·m² reflected to each
#:   joint; joint friction ``F_v = 2`` N·m·s/rad, ``F_c = 0.5`` N·m (about 10% of the torque
#:   limits at working speeds, as the paper's friction is of its force limits).
#: - limits of the paper's character: ``tau = ±14`` N·m (at rest they allow about 0.56 m/s²,
#:   0.44 to 0.8 between the 10th and 90th percentiles of the box; paper: 0.5 and 0.84), so
#:   the torques bind when time is tight; ``v_max = 0.3`` m/s, binding on long moves (the
#:   longest shortest admissible path between SPEC §6 pairs is about 2.0 m, 6.7 s at
#:   ``v_max``, under ``T_max``); ``a_max = 2`` m/s²; periods ``[0.005, 0.7]`` s; ``T_max = 10`` s.
FIVE_BAR_DEFAULTS: dict[str, dict[str, object]] = {
    "machine": {"kind": FiveBar.kind, **{f.name: f.default for f in dataclasses.fields(FiveBar)}},
    "workspace": {"x_min": -0.8, "x_max": 0.8, "y_min": -0.3, "y_max": 0.9},
    "limits": {
        "h_min": 0.005,
        "h_max": 0.7,
        "tau_min": (-14.0, -14.0),
        "tau_max": (14.0, 14.0),
        "v_max": 0.3,
        "a_max": 2.0,
        "kappa_min": 1.0,
        "kappa_max": 8.0,
        "T_max": 10.0,
    },
    "problem": {"N": 20},
}
