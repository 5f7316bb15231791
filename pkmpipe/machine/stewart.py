"""The 6-DOF Gough–Stewart platform (6-6 UPS), SPEC §12: kinematics and dynamics in task coordinates.

Geometry. Six prismatic legs join base points ``b_i`` (fixed frame, plane ``z = 0``) to platform
points ``p_i`` (platform frame, plane ``z = 0``). Both sets lie on circles, radii ``r_b`` and
``r_p``, in pairs at ``∓alpha`` about 0°, 120°, 240°: leg ``2k+1`` joins ``b`` at
``120k° - alpha_b`` to ``p`` at ``120k° - alpha_p``, leg ``2k+2`` the ``+`` points (legs are
numbered 1…6, array index 0…5). With ``alpha_p`` near 60° the platform pairs straddle 60°, 180°,
300°, as on most hexapods.

Task coordinates ``X = (x, y, z, phi, theta, psi)`` (m, m, m, rad, rad, rad): the platform
centre (origin of the platform frame) in the fixed frame, and Z-Y-X Euler angles,

    R(phi, theta, psi) = Rz(psi) Ry(theta) Rx(phi)

(yaw ``psi`` about z, then pitch ``theta`` about the new y, then roll ``phi`` about the newest x:
intrinsic Z-Y'-X'', the same matrix as extrinsic rotations about fixed x, y, z in that order).
The parametrization is singular at ``theta = ±90°`` (``det E = cos theta``); the machine keeps
the *tilt* — the angle between the platform normal ``R e_z`` and the fixed ``e_z``,
``cos(tilt) = cos(phi) cos(theta)`` — below :attr:`Stewart.tilt_max`, and since
``|theta| <= tilt`` this keeps far from it. Task velocities are Euler-angle *rates*: the angular
velocity is ``omega = E(eta) etȧ`` in the fixed frame and ``omega_b = E_b(eta) etȧ`` in the
platform frame (``E_b = Rᵀ E``), ``eta = (phi, theta, psi)``.

Joints ``q = l`` (m), the leg lengths ``l_i = |x + R p_i - b_i|``; ``l̇ = J(X) Ẋ`` with row
``J_i = [n_iᵀ, (R p_i × n_i)ᵀ E]``, ``n_i`` the unit leg vector. Actuator forces ``tau`` (N),
positive pushing the platform away from the base.

Dynamics (SPEC §2, eq. 6 in task coordinates), gravity ``g`` along ``-z``:
``M(X) Ẍ + c(X, Ẋ) + G(X) + f_c(Ẋ) = Jᵀ (tau - tau_f(l̇))``. Bodies:

- the platform, a rigid body of mass ``m_p``, inertia tensor ``I_p`` about its centre of mass
  in the platform frame, centre of mass at ``com`` (platform frame);
- each leg, two bodies on the leg axis: the *cylinder*, attached to the base U-joint, centre of
  mass at ``e_cyl`` from ``b_i``; the *piston*, attached to the platform joint, centre of mass at
  ``e_pis`` from the platform point (so at ``l - e_pis`` from ``b_i``). Each is axisymmetric with
  transverse moment of inertia ``I_cyl`` / ``I_pis`` about its centre of mass and **no axial
  moment of inertia** (choice: the spin of a UPS leg about its axis depends on the U-joint
  orientation; in the default design the axial moments are at most 0.4% of the transverse
  ones and 0.05% of a leg's inertia about its base joint, see :data:`STEWART_SOURCE`). A leg's angular velocity is then ``n × ṅ`` whatever its spin, and
  ``T_leg = ½ m_pis l̇² + ½ K(l) |ṅ|²`` with
  ``K(l) = m_cyl e_cyl² + I_cyl + I_pis + m_pis (l - e_pis)²``.

The closed-form inverse dynamics is Newton–Euler: the platform's wrench in the quasi-velocities
``(ẋ, omega)`` mapped by ``Eᵀ``, plus per leg the force ``f_i`` its Lagrangian asks of the
platform joint, mapped by ``A_iᵀ = [I; Eᵀ [R p_i]×]``.

Friction at the prismatic joints as SPEC §2, ``tau_f = F_v l̇ + F_c (2/pi) atan(l̇/eps_f)``; the
task-space contact force ``f_c = C_v Ẋ + C_d (2/pi) atan(Ẋ/eps_f)`` (six entries each) is zero by
default.

Every method takes numpy arrays or torch tensors, batched over leading axes (autograd passes
through); the legs are a vectorized axis of length 6, never a Python loop.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from pkmpipe.exceptions import ConfigError, KinematicsError
from pkmpipe.machine._array import constant, namespace, stack_last
from pkmpipe.machine.base import Machine

Vec3 = tuple[float, float, float]
Vec6 = tuple[float, float, float, float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# --- the published design --------------------------------------------------------------------

#: Where the default design comes from.
STEWART_SOURCE = """\
Geometry and bodies: the Stewart platform of The MathWorks' SimMechanics controls case study,
J. Smith and J. Wendlandt, "Creating a Stewart Platform Model Using SimMechanics", MATLAB Digest /
MathWorks Technical Article (2002), and its set-up script (SimMechanics demo, © 1998–2003 The
MathWorks): base radius 3.0 m, top radius 1.0 m, base points ±2.5° about 0°/120°/240°, top points
±10° about 60°/180°/300° (here alpha_p = 60° - 10° = 50°, the same points and the same leg
pairing), home height 2.0 m; steel of density 76e3/9.81 kg/m³; top plate a solid disc of
thickness 0.05 m; each leg a lower tube (outer radius 0.05 m, inner 0.03 m) and an upper solid
rod (radius 0.03 m), each 0.75 of the home leg length long, their centres 3/8 of it from the base
and from the top joint. Masses and transverse inertias below follow from these by the formulas
of uniform cylinders; the legs' axial inertias (0.157 and 0.023 kg·m²) are left out (see the
module docstring).

Choices (the source gives none of these): leg stroke [2.50, 3.85] m (inside the telescope's
geometric range 0.75…1.5 of the home length, 2.37…4.73 m), tilt limit 20° (there ``E`` has
condition number sqrt((1 + sin 20°)/(1 - sin 20°)) = 1.43 at most), friction as SPEC §2 scaled to
the actuators (about 3% of the force limit dry, 300 N viscous at 0.2 m/s), the workspace box and
the limits of :data:`STEWART_DEFAULTS`; see there.
"""

_RHO = 76e3 / 9.81  # steel, kg/m³ (source)
_R_B, _R_P, _Z_HOME = 3.0, 1.0, 2.0
_ALPHA_B, _ALPHA_P = math.radians(2.5), math.radians(60.0 - 10.0)
_PLATE_T = 0.05
_TUBE_RO, _TUBE_RI, _ROD_R = 0.05, 0.03, 0.03
# home leg length |p_1 - b_1| (all six are equal by symmetry)
_L_HOME = math.sqrt(
    _R_B**2 + _R_P**2 - 2 * _R_B * _R_P * math.cos(_ALPHA_P - _ALPHA_B) + _Z_HOME**2
)
_PART_LEN = 0.75 * _L_HOME
_M_PLATE = _RHO * math.pi * _R_P**2 * _PLATE_T
_M_TUBE = _RHO * math.pi * (_TUBE_RO**2 - _TUBE_RI**2) * _PART_LEN
_M_ROD = _RHO * math.pi * _ROD_R**2 * _PART_LEN
_I_TUBE = _M_TUBE * (3 * (_TUBE_RO**2 + _TUBE_RI**2) + _PART_LEN**2) / 12
_I_ROD = _M_ROD * (3 * _ROD_R**2 + _PART_LEN**2) / 12
_I_PLATE_XY = _M_PLATE * (3 * _R_P**2 + _PLATE_T**2) / 12
_I_PLATE_Z = _M_PLATE * _R_P**2 / 2


def _cross(xp: Any, a: Any, b: Any) -> Any:
    """``a × b`` over the last axis (length 3), broadcast."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return stack_last(xp, [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _dot(a: Any, b: Any) -> Any:
    return (a * b).sum(-1)


def _matvec(A: Any, v: Any) -> Any:
    """``A v`` for ``A`` (..., m, k) and ``v`` (..., k)."""
    return (A @ v[..., None])[..., 0]


def _mat3(xp: Any, rows: list[list[Any]]) -> Any:
    return xp.stack([stack_last(xp, r) for r in rows], -2)


def _smooth_sign(xp: Any, v: Any, eps: float) -> Any:
    return (2.0 / math.pi) * xp.arctan(v / eps)


@dataclass(frozen=True)
class _Pose:
    """Per-pose quantities shared by kinematics and dynamics (shapes ``(...)`` unless noted)."""

    R: Any  # (..., 3, 3)
    E: Any  # (..., 3, 3) fixed-frame Euler-rate matrix
    r: Any  # (..., 6, 3) R p_i
    u: Any  # (..., 6, 3) leg vectors
    l: Any  # (..., 6)
    n: Any  # (..., 6, 3)


@dataclass(frozen=True)
class Stewart(Machine):
    """Gough–Stewart platform (6-6 UPS) with two-part legs; defaults: :data:`STEWART_SOURCE`.

    Attributes (SI units)
    ---------------------
    r_b, r_p : float
        Radii of the base and platform joint circles (m).
    alpha_b, alpha_p : float
        Half-angles of the joint pairs about 0°/120°/240° (rad).
    z_home : float
        Height of the platform centre at the home pose ``(0, 0, z_home, 0, 0, 0)`` (m).
    m_p : float
        Platform mass (kg). ``I_p``: its inertia tensor about its centre of mass in the platform
        frame (kg·m², 3×3 nested tuple). ``com``: its centre of mass in the platform frame (m).
    m_cyl, m_pis : float
        Leg cylinder and piston masses (kg); ``e_cyl`` (from ``b_i``), ``e_pis`` (from the
        platform joint): their centres of mass on the leg axis (m); ``I_cyl``, ``I_pis``: their
        transverse moments of inertia about their centres (kg·m²).
    l_min, l_max : float
        Leg stroke (m). ``tilt_max``: tilt limit (rad), ``< 90°``.
    length_scale : float
        Characteristic length (m) dividing the angular columns of the Jacobian in
        :meth:`condition_number` (default the platform radius ``r_p``).
    g : float
        Gravity (m/s²) along ``-z``; 0 turns it off.
    F_v, F_c, eps_f : float
        Joint friction (N·s/m, N, m/s), SPEC §2.
    C_v, C_d, C_dec : 6-tuples
        Task-space contact force and its decoupling gains (SPEC §2–3), zero by default.
    """

    kind: ClassVar[str] = "stewart"
    task_names: ClassVar[tuple[str, ...]] = ("x", "y", "z", "phi", "theta", "psi")
    velocity_names: ClassVar[tuple[str, ...]] = ("xd", "yd", "zd", "phid", "thetad", "psid")
    task_units: ClassVar[tuple[str, ...]] = ("m", "m", "m", "rad", "rad", "rad")
    joint_names: ClassVar[tuple[str, ...]] = tuple(f"l{i}" for i in range(1, 7))
    joint_units: ClassVar[tuple[str, ...]] = ("m",) * 6
    actuator_names: ClassVar[tuple[str, ...]] = tuple(f"tau{i}" for i in range(1, 7))
    actuator_units: ClassVar[tuple[str, ...]] = ("N",) * 6
    payload_key: ClassVar[str] = "m_p"
    #: Indices of the position and Euler-angle coordinates in ``X``.
    linear: ClassVar[slice] = slice(0, 3)
    angular: ClassVar[slice] = slice(3, 6)

    r_b: float = _R_B
    r_p: float = _R_P
    alpha_b: float = _ALPHA_B
    alpha_p: float = _ALPHA_P
    z_home: float = _Z_HOME
    m_p: float = _M_PLATE
    I_p: Mat3 = (
        (_I_PLATE_XY, 0.0, 0.0),
        (0.0, _I_PLATE_XY, 0.0),
        (0.0, 0.0, _I_PLATE_Z),
    )
    com: Vec3 = (0.0, 0.0, 0.0)
    m_cyl: float = _M_TUBE
    m_pis: float = _M_ROD
    e_cyl: float = 0.375 * _L_HOME
    e_pis: float = 0.375 * _L_HOME
    I_cyl: float = _I_TUBE
    I_pis: float = _I_ROD
    l_min: float = 2.50
    l_max: float = 3.85
    tilt_max: float = math.radians(20.0)
    length_scale: float = _R_P
    g: float = 9.81
    F_v: float = 1500.0
    F_c: float = 250.0
    eps_f: float = 0.005
    C_v: Vec6 = (0.0,) * 6
    C_d: Vec6 = (0.0,) * 6
    C_dec: Vec6 = (0.0,) * 6
    _cache: dict[str, Any] = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first parameter that is not allowed."""
        for name in ("r_b", "r_p", "z_home", "m_p", "l_min", "l_max", "tilt_max", "eps_f"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"machine.{name} = {v} must be a positive number")
        for name in ("length_scale",):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"machine.{name} = {v} must be a positive number")
        for name in ("m_cyl", "m_pis", "e_cyl", "e_pis", "I_cyl", "I_pis", "F_v", "F_c", "g"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"machine.{name} = {v} must be a non-negative number")
        if not self.l_min < self.l_max:
            raise ConfigError(
                f"machine.l_max = {self.l_max} must exceed machine.l_min = {self.l_min}"
            )
        if not self.tilt_max < math.pi / 2:
            raise ConfigError(
                f"machine.tilt_max = {self.tilt_max} rad must stay below pi/2 (the Euler "
                "parametrization is singular at theta = ±90°)"
            )
        Ip = np.asarray(self.I_p, dtype=float)
        if Ip.shape != (3, 3) or not np.allclose(Ip, Ip.T) or np.linalg.eigvalsh(Ip).min() <= 0:
            raise ConfigError(
                f"machine.I_p = {self.I_p} must be a symmetric positive definite 3×3 tensor"
            )
        for name in ("com", "C_v", "C_d", "C_dec"):
            v = np.asarray(getattr(self, name), dtype=float)
            size = 3 if name == "com" else 6
            if v.shape != (size,) or not np.all(np.isfinite(v)):
                raise ConfigError(f"machine.{name} = {getattr(self, name)} must be {size} numbers")

    # --- constant geometry ----------------------------------------------------------------------

    @cached_property
    def base_points(self) -> np.ndarray:
        """``b_i`` in the fixed frame (m), shape ``(6, 3)``."""
        return self._circle(self.r_b, self.alpha_b)

    @cached_property
    def platform_points(self) -> np.ndarray:
        """``p_i`` in the platform frame (m), shape ``(6, 3)``."""
        return self._circle(self.r_p, self.alpha_p)

    @staticmethod
    def _circle(radius: float, alpha: float) -> np.ndarray:
        ang = np.array([2 * math.pi / 3 * k + s * alpha for k in range(3) for s in (-1.0, 1.0)])
        return radius * np.stack([np.cos(ang), np.sin(ang), np.zeros(6)], -1)

    @property
    def home(self) -> np.ndarray:
        """Home pose ``(0, 0, z_home, 0, 0, 0)``, shape ``(6,)``."""
        return np.array([0.0, 0.0, self.z_home, 0.0, 0.0, 0.0])

    @property
    def has_contact(self) -> bool:
        """True where the task-space contact force is not identically zero."""
        return any(c != 0.0 for c in (*self.C_v, *self.C_d))

    def _consts(self, xp: Any, like: Any) -> dict[str, Any]:
        """The constant arrays in ``like``'s namespace and dtype (cached per namespace/dtype)."""
        key = f"{xp.__name__}:{like.dtype}"
        c = self._cache.get(key)
        if c is None:
            c = {
                "b": constant(xp, self.base_points, like),
                "p": constant(xp, self.platform_points, like),
                "I_p": constant(xp, self.I_p, like),
                "com": constant(xp, self.com, like),
                "g": constant(xp, (0.0, 0.0, -self.g), like),
                "C_v": constant(xp, self.C_v, like),
                "C_d": constant(xp, self.C_d, like),
                "C_dec": constant(xp, self.C_dec, like),
            }
            self._cache[key] = c
        return c

    # --- orientation ----------------------------------------------------------------------------

    @staticmethod
    def _trig(eta: Any) -> tuple[Any, ...]:
        xp = namespace(eta)
        phi, th, psi = eta[..., 0], eta[..., 1], eta[..., 2]
        return xp.cos(phi), xp.sin(phi), xp.cos(th), xp.sin(th), xp.cos(psi), xp.sin(psi)

    def rotation(self, eta: Any) -> Any:
        """``R = Rz(psi) Ry(theta) Rx(phi)`` of Euler angles ``eta = (phi, theta, psi)`` (rad),
        shape ``(..., 3) -> (..., 3, 3)``; ``R`` maps platform-frame vectors to the fixed frame."""
        xp = namespace(eta)
        cf, sf, ct, st, cp, sp = self._trig(eta)
        return _mat3(
            xp,
            [
                [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
                [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
                [-st, ct * sf, ct * cf],
            ],
        )

    def euler_rate_matrix(self, eta: Any, frame: str = "fixed") -> Any:
        """``E`` with ``omega = E etȧ`` (fixed frame) or ``E_b`` with ``omega_b = E_b etȧ``
        (``frame = "body"``, ``E_b = Rᵀ E``), shape ``(..., 3) -> (..., 3, 3)``; ``det = cos theta``."""
        xp = namespace(eta)
        cf, sf, ct, st, cp, sp = self._trig(eta)
        z, o = 0.0 * cf, 0.0 * cf + 1.0
        if frame == "fixed":
            return _mat3(xp, [[cp * ct, -sp, z], [sp * ct, cp, z], [-st, z, o]])
        if frame == "body":
            return _mat3(xp, [[o, z, -st], [z, cf, sf * ct], [z, -sf, cf * ct]])
        raise ValueError(f"frame = {frame!r} is not allowed: 'fixed' or 'body'")

    def euler_rate_matrix_derivative(self, eta: Any, etad: Any, frame: str = "fixed") -> Any:
        """``dE/dt`` (or ``dE_b/dt``) along Euler rates ``etad`` (rad/s), shape ``(..., 3, 3)``;
        ``omegȧ = E etä + Ė etȧ``."""
        xp = namespace(eta, etad)
        cf, sf, ct, st, cp, sp = self._trig(eta)
        fd, td, pd = etad[..., 0], etad[..., 1], etad[..., 2]
        z = 0.0 * (cf * fd)
        if frame == "fixed":
            return _mat3(
                xp,
                [
                    [-sp * ct * pd - cp * st * td, -cp * pd, z],
                    [cp * ct * pd - sp * st * td, -sp * pd, z],
                    [-ct * td, z, z],
                ],
            )
        if frame == "body":
            return _mat3(
                xp,
                [
                    [z, z, -ct * td],
                    [z, -sf * fd, cf * ct * fd - sf * st * td],
                    [z, -cf * fd, -sf * ct * fd - cf * st * td],
                ],
            )
        raise ValueError(f"frame = {frame!r} is not allowed: 'fixed' or 'body'")

    def angular_velocity(self, X: Any, Xd: Any, frame: str = "fixed") -> Any:
        """Platform angular velocity (rad/s) in the fixed or platform (``"body"``) frame,
        shape ``(..., 3)``."""
        return _matvec(self.euler_rate_matrix(X[..., 3:6], frame), Xd[..., 3:6])

    def tilt(self, X: Any) -> Any:
        """Angle (rad) between the platform normal and the fixed z axis, shape ``(...)``."""
        xp = namespace(X)
        c = xp.cos(X[..., 3]) * xp.cos(X[..., 4])
        return xp.arccos(xp.clip(c, -1.0, 1.0))

    # --- kinematics -----------------------------------------------------------------------------

    def _pose(self, X: Any) -> _Pose:
        xp = namespace(X)
        k = self._consts(xp, X)
        R = self.rotation(X[..., 3:6])
        E = self.euler_rate_matrix(X[..., 3:6])
        r = k["p"] @ R.mT  # (..., 6, 3): row i is (R p_i)ᵀ
        u = X[..., None, 0:3] + r - k["b"]
        l = xp.sqrt((u * u).sum(-1))
        return _Pose(R=R, E=E, r=r, u=u, l=l, n=u / l[..., None])

    def platform_joints(self, X: Any) -> Any:
        """Platform joint positions ``x + R p_i`` in the fixed frame (m), shape ``(..., 6, 3)``."""
        xp = namespace(X)
        return X[..., None, 0:3] + self._consts(xp, X)["p"] @ self.rotation(X[..., 3:6]).mT

    def leg_lengths(self, X: Any) -> Any:
        """``l_i = |x + R p_i - b_i|`` (m), shape ``(..., 6)``, without any reach check."""
        return self._pose(X).l

    def inverse_kinematics(self, X: Any) -> Any:
        """Leg lengths (m), shape ``(..., 6)``. Raises :class:`KinematicsError` (numpy input) for a
        pose beyond the tilt limit or with a leg outside the stroke ``[l_min, l_max]``."""
        l = self.leg_lengths(X)
        if namespace(X) is np:
            self._check_reach(np.asarray(X), np.asarray(l))
        return l

    def _check_reach(self, X: np.ndarray, l: np.ndarray) -> None:
        tilt = self.tilt(X)
        bad = tilt >= self.tilt_max
        if np.any(bad):
            i = _first(bad)
            raise KinematicsError(
                f"pose X{_idx(i)} = {_fmt(X[i])} tilts "
                f"{math.degrees(float(tilt[i])):.2f}° beyond the tilt limit "
                f"machine.tilt_max = {math.degrees(self.tilt_max):.2f}°"
            )
        out = (l < self.l_min) | (l > self.l_max)
        if np.any(out):
            j = _first(out)
            i, leg = j[:-1], j[-1]
            raise KinematicsError(
                f"pose X{_idx(i)} = {_fmt(X[i])} needs leg {leg + 1} length "
                f"{float(l[j]):.4f} m outside the stroke "
                f"[machine.l_min, machine.l_max] = [{self.l_min}, {self.l_max}] m"
            )

    def forward_kinematics(
        self, q: Any, X0: Any = None, *, tol: float = 1e-12, max_iter: int = 60
    ) -> np.ndarray:
        """Pose ``X`` (numpy, shape ``(..., 6)``) with leg lengths ``q`` (m), by damped Newton.

        Starts from ``X0`` (broadcast against ``q``'s batch shape) or the home pose; every step
        solves ``J ΔX = q - l(X)`` and is halved until the residual norm decreases. Converged
        when ``max |l(X) - q| <= tol`` (m). Raises :class:`KinematicsError` where ``q`` is
        outside the stroke, Newton does not converge, or it lands beyond the tilt limit (another
        assembly mode).
        """
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (6,):
            raise KinematicsError(
                f"leg lengths q must have 6 entries per pose, got shape {q.shape}"
            )
        out = (q < self.l_min) | (q > self.l_max)
        if np.any(out):
            j = _first(out)
            raise KinematicsError(
                f"leg {j[-1] + 1} length q{_idx(j)} = {float(q[j]):.4f} m is outside the stroke "
                f"[machine.l_min, machine.l_max] = [{self.l_min}, {self.l_max}] m"
            )
        batch = q.shape[:-1]
        X = np.array(np.broadcast_to(self.home if X0 is None else X0, (*batch, 6)), dtype=float)
        res = self.leg_lengths(X) - q
        err = np.abs(res).max(-1)
        for _ in range(max_iter):
            active = err > tol
            if not np.any(active):
                break
            Xa, ra = X[active], res[active]
            try:
                step = -np.linalg.solve(self.jacobian(Xa), ra[..., None])[..., 0]
            except np.linalg.LinAlgError as e:
                raise KinematicsError(
                    "forward kinematics met a singular Jacobian; give a closer initial pose X0"
                ) from e
            norm0 = np.linalg.norm(ra, axis=-1)
            t = np.ones(len(Xa))
            for _ in range(30):
                Xt = Xa + t[:, None] * step
                rt = self.leg_lengths(Xt) - q[active]
                worse = np.linalg.norm(rt, axis=-1) >= norm0
                if not np.any(worse):
                    break
                t = np.where(worse, 0.5 * t, t)
            X[active], res[active] = Xt, rt
            err = np.abs(res).max(-1)
        if np.any(err > tol):
            j = _first(err)
            raise KinematicsError(
                f"forward kinematics did not converge for q{_idx(j)} = {_fmt(q[j])} within "
                f"{max_iter} Newton steps (residual {float(err[j]):.3g} m); give a closer X0"
            )
        tilt = self.tilt(X)
        if np.any(tilt >= self.tilt_max):
            j = _first(tilt)
            raise KinematicsError(
                f"forward kinematics of q{_idx(j)} = {_fmt(q[j])} lands at tilt "
                f"{math.degrees(float(tilt[j])):.2f}° beyond machine.tilt_max = "
                f"{math.degrees(self.tilt_max):.2f}° (another assembly mode); give a closer X0"
            )
        return X

    def jacobian(self, X: Any) -> Any:
        """``J(X)`` (rows legs, columns ``X``; m/m and m/rad), shape ``(..., 6, 6)``, ``l̇ = J Ẋ``."""
        return self._jacobian(namespace(X), self._pose(X))

    @staticmethod
    def _jacobian(xp: Any, P: _Pose) -> Any:
        return xp.concatenate([P.n, _cross(xp, P.r, P.n) @ P.E], -1)

    def twist_jacobian(self, X: Any) -> Any:
        """``[n_iᵀ, (R p_i × n_i)ᵀ]``, shape ``(..., 6, 6)``: ``l̇ = J_w (ẋ, omega)`` with the
        fixed-frame angular velocity ``omega`` (the Euler-rate factor ``E`` left out)."""
        xp = namespace(X)
        P = self._pose(X)
        return xp.concatenate([P.n, _cross(xp, P.r, P.n)], -1)

    def jacobian_derivative(self, X: Any, Xd: Any) -> Any:
        """``dJ/dt`` along ``Ẋ``, shape ``(..., 6, 6)``; ``l̈ = J Ẍ + J̇ Ẋ``."""
        xp = namespace(X, Xd)
        P = self._pose(X)
        eta, etad = X[..., 3:6], Xd[..., 3:6]
        omega = _matvec(P.E, etad)
        Ed = self.euler_rate_matrix_derivative(eta, etad)
        rd = _cross(xp, omega[..., None, :], P.r)
        v = Xd[..., None, 0:3] + rd
        ld = _dot(P.n, v)
        nd = (v - ld[..., None] * P.n) / P.l[..., None]
        rxn = _cross(xp, P.r, P.n)
        rxn_d = _cross(xp, rd, P.n) + _cross(xp, P.r, nd)
        return xp.concatenate([nd, rxn_d @ P.E + rxn @ Ed], -1)

    def condition_number(self, X: Any) -> Any:
        """2-norm condition number of ``J_w diag(1, 1, 1, 1/L, 1/L, 1/L)``, ``L =`` :attr:`length_scale`,
        shape ``(...)``.

        ``J_w`` is :meth:`twist_jacobian`: kappa measures the machine, not the Euler
        parametrization (``J = J_w diag(I, E)``, and ``E`` is orthogonal at zero tilt). Computed
        from the extreme eigenvalues of ``J_sᵀ J_s``; it is not differentiable where an extreme
        singular value is multiple (the home pose, by the platform's 3-fold symmetry) — use
        :meth:`condition_number_smooth` where second derivatives are needed.
        """
        xp = namespace(X)
        Js = self._scaled_twist_jacobian(X)
        lam = xp.linalg.eigvalsh(Js.mT @ Js)
        return xp.sqrt(lam[..., -1] / lam[..., 0])

    def condition_number_smooth(self, X: Any, p: int = 16) -> Any:
        """Smooth upper bound of :meth:`condition_number`, shape ``(...)``:
        ``(tr(Gᵖ) tr(G⁻ᵖ))^(1/(2p))`` with ``G = J_sᵀ J_s``; ``kappa <= kappa_p <= 6^(1/p) kappa``
        (``p = 16``: at most 11.8% above). ``p`` must be a power of 2 (repeated squaring)."""
        if p < 1 or p & (p - 1):
            raise ValueError(f"p = {p} is not allowed: a power of 2")
        xp = namespace(X)
        Js = self._scaled_twist_jacobian(X)
        G = Js.mT @ Js
        # scale to unit trace: kappa is scale-free and the powers stay near 1
        G = G / G.diagonal(0, -2, -1).sum(-1)[..., None, None]
        Gi = xp.linalg.inv(G)
        A, B = G, Gi
        k = 1
        while k < p:
            A, B, k = A @ A, B @ B, 2 * k
        tA, tB = A.diagonal(0, -2, -1).sum(-1), B.diagonal(0, -2, -1).sum(-1)
        return (tA * tB) ** (1.0 / (2 * p))

    def _scaled_twist_jacobian(self, X: Any) -> Any:
        xp = namespace(X)
        P = self._pose(X)
        return xp.concatenate([P.n, _cross(xp, P.r, P.n) / self.length_scale], -1)

    def reach_margin(self, X: Any) -> Any:
        """Margin (m) to the reachable region, shape ``(...)``, ``> 0`` inside: the least of every
        leg's distance to its stroke ends and the tilt margin
        ``length_scale (cos phi cos theta - cos tilt_max) / sin tilt_max`` (smooth; about
        ``length_scale (tilt_max - tilt)`` near the limit). No exception."""
        xp = namespace(X)
        l = self.leg_lengths(X)
        legs = xp.amin(xp.minimum(l - self.l_min, self.l_max - l), -1)
        c = xp.cos(X[..., 3]) * xp.cos(X[..., 4])
        tilt = self.length_scale * (c - math.cos(self.tilt_max)) / math.sin(self.tilt_max)
        return xp.minimum(legs, tilt)

    # --- dynamics -------------------------------------------------------------------------------

    def _leg_constants(self) -> tuple[float, float, float]:
        """``K(l) = k0 + m_pis (l - e_pis)²`` and ``S(l) = s0 + m_pis (l - e_pis)``."""
        k0 = self.m_cyl * self.e_cyl**2 + self.I_cyl + self.I_pis
        s0 = self.m_cyl * self.e_cyl
        return k0, s0, self.m_pis

    def mass_matrix(self, X: Any) -> Any:
        """``M(X)`` (kg, kg·m/rad, kg·m²/rad²), shape ``(..., 6, 6)``: the platform's
        ``m Bᵀ B + diag(0, Eᵀ I_w E)`` (``B = [I, -[R c]× E]``) plus, per leg,
        ``A_iᵀ (m_pis n nᵀ + K/l² (I - n nᵀ)) A_i`` with ``A_i = ∂u_i/∂X = [I, -[R p_i]× E]``."""
        xp = namespace(X)
        k = self._consts(xp, X)
        P = self._pose(X)
        eye = constant(xp, np.eye(3), X)
        # platform
        rc = _matvec(P.R, k["com"])
        Bp = xp.concatenate([eye + 0.0 * P.E, -_skew(xp, rc) @ P.E], -1)  # (..., 3, 6)
        Iw = P.R @ k["I_p"] @ P.R.mT
        EIE = P.E.mT @ Iw @ P.E
        M = self.m_p * (Bp.mT @ Bp)
        M = M + xp.concatenate(
            [
                xp.concatenate([0.0 * EIE, 0.0 * EIE], -1),
                xp.concatenate([0.0 * EIE, EIE], -1),
            ],
            -2,
        )
        # legs
        k0, _, m2 = self._leg_constants()
        K = k0 + m2 * (P.l - self.e_pis) ** 2
        nn = P.n[..., :, None] * P.n[..., None, :]  # (..., 6, 3, 3)
        Mu = m2 * nn + (K / P.l**2)[..., None, None] * (eye - nn)
        A = xp.concatenate(
            [eye + 0.0 * Mu, -_skew(xp, P.r) @ P.E[..., None, :, :]], -1
        )  # (..., 6, 3, 6)
        return M + (A.mT @ Mu @ A).sum(-3)

    def _task_force(
        self, X: Any, Xd: Any, Xdd: Any, with_gravity: bool, pose: _Pose | None = None
    ) -> Any:
        """``M Ẍ + c + G`` (``G`` only if ``with_gravity``) by Newton–Euler, shape ``(..., 6)``;
        ``Xd`` or ``Xdd`` may be ``None`` (zero); ``pose`` is :meth:`_pose` of ``X`` if known."""
        xp = namespace(X, Xd, Xdd)
        k = self._consts(xp, X)
        P = self._pose(X) if pose is None else pose
        eta = X[..., 3:6]
        gvec = k["g"] if (with_gravity and self.g != 0.0) else None
        # platform angular velocity/acceleration (fixed frame), accelerations of its points
        omega = None if Xd is None else _matvec(P.E, Xd[..., 3:6])
        if Xdd is None:
            alpha = None
            acc0 = None
        else:
            alpha = _matvec(P.E, Xdd[..., 3:6])
            acc0 = Xdd[..., 0:3]
        if omega is not None:
            Ed = self.euler_rate_matrix_derivative(eta, Xd[..., 3:6])
            a_w = _matvec(Ed, Xd[..., 3:6])
            alpha = a_w if alpha is None else alpha + a_w

        def point_acc(r: Any, per_leg: bool) -> Any:
            """Acceleration of the platform point(s) ``x + r``, or None where it is zero."""

            def lift(a: Any) -> Any:
                return a[..., None, :] if per_leg else a

            a = None if acc0 is None else lift(acc0) + 0.0 * r
            if alpha is not None:
                t = _cross(xp, lift(alpha), r)
                a = t if a is None else a + t
            if omega is not None:
                w = lift(omega)
                t = _cross(xp, w, _cross(xp, w, r))
                a = t if a is None else a + t
            return a

        zero3 = 0.0 * X[..., 0:3]
        # platform: force on it f = m (a_c - g), moment about the reference point
        rc = _matvec(P.R, k["com"])
        a_c = point_acc(rc, per_leg=False)
        f = zero3 if a_c is None else self.m_p * a_c
        if gvec is not None:
            f = f - self.m_p * gvec
        Rt = P.R.mT

        def Iw(a: Any) -> Any:  # R I_p Rᵀ a
            return _matvec(P.R, _matvec(k["I_p"], _matvec(Rt, a)))

        mom = _cross(xp, rc, f)
        if alpha is not None:
            mom = mom + Iw(alpha)
        if omega is not None:
            mom = mom + _cross(xp, omega, Iw(omega))
        # legs: f_i = n [m2 (l̈ - (l - e2)|ṅ|² - g·n)] + (K' l̇ ṅ + K (P n̈) - S (g - (g·n) n)) / l
        k0, s0, m2 = self._leg_constants()
        n, l = P.n, P.l
        lc = l - self.e_pis
        K = k0 + m2 * lc**2
        ap = point_acc(P.r, per_leg=True)  # (..., 6, 3) or None
        axial = 0.0 * l
        trans = 0.0 * n
        if omega is not None:
            v = Xd[..., None, 0:3] + _cross(xp, omega[..., None, :], P.r)
            ld = _dot(n, v)
            nd = (v - ld[..., None] * n) / l[..., None]
            nd2 = _dot(nd, nd)
            axial = axial + m2 * (l * nd2 - lc * nd2)  # l̈ gets + l |ṅ|²
            trans = (
                trans + (2.0 * m2 * lc * ld)[..., None] * nd - (2.0 * K * ld / l)[..., None] * nd
            )
        if ap is not None:
            na = _dot(n, ap)
            axial = axial + m2 * na
            trans = trans + (K / l)[..., None] * (ap - na[..., None] * n)
        if gvec is not None:
            gn = _dot(n, gvec + 0.0 * n)
            S = s0 + m2 * lc
            axial = axial - m2 * gn
            trans = trans - S[..., None] * (gvec - gn[..., None] * n)
        f_leg = axial[..., None] * n + trans / l[..., None]  # (..., 6, 3)
        F_lin = f + f_leg.sum(-2)
        F_rot = mom + _cross(xp, P.r, f_leg).sum(-2)
        return xp.concatenate([F_lin, _matvec(P.E.mT, F_rot)], -1)

    def coriolis(self, X: Any, Xd: Any) -> Any:
        """``c(X, Ẋ)`` (N, N·m), shape ``(..., 6)``: Lagrange's velocity terms."""
        return self._task_force(X, Xd, None, with_gravity=False)

    def gravity(self, X: Any) -> Any:
        """``G(X) = ∂V/∂X`` (N, N·m), shape ``(..., 6)``; zero for ``g = 0``."""
        return self._task_force(X, None, None, with_gravity=True)

    def joint_friction(self, qd: Any) -> Any:
        """``F_v l̇ + F_c (2/π) atan(l̇/eps_f)`` (N), shape ``qd.shape``."""
        xp = namespace(qd)
        return self.F_v * qd + self.F_c * _smooth_sign(xp, qd, self.eps_f)

    def task_contact_force(self, Xd: Any) -> Any:
        """``C_v Ẋ + C_d (2/π) atan(Ẋ/eps_f)`` (N, N·m), shape ``(..., 6)``."""
        xp = namespace(Xd)
        if not self.has_contact:
            return 0.0 * Xd
        k = self._consts(xp, Xd)
        return k["C_v"] * Xd + k["C_d"] * _smooth_sign(xp, Xd, self.eps_f)

    def decoupled_acceleration(self, Xd: Any, v: Any) -> Any:
        """``Ẍ = v - C_dec f_c(Ẋ)`` (eq. 19), shape ``(..., 6)``."""
        if not self.has_contact or all(c == 0.0 for c in self.C_dec):
            return v
        xp = namespace(Xd, v)
        return v - self._consts(xp, Xd)["C_dec"] * self.task_contact_force(Xd)

    def potential_energy(self, X: Any) -> Any:
        """Gravitational potential energy (J) relative to ``z = 0``, shape ``(...)``."""
        xp = namespace(X)
        k = self._consts(xp, X)
        P = self._pose(X)
        zc = X[..., 2] + _matvec(P.R, k["com"])[..., 2]
        _, s0, m2 = self._leg_constants()
        legs = ((s0 + m2 * (P.l - self.e_pis)) * P.n[..., 2]).sum(-1)
        return self.g * (self.m_p * zc + legs)

    def inverse_dynamics(self, X: Any, Xd: Any, Xdd: Any) -> Any:
        """Actuator forces ``tau = J^{-T}(M Ẍ + c + G + f_c) + tau_f(J Ẋ)`` (N), shape ``(..., 6)``.

        Closed form: one Newton–Euler pass (:meth:`_task_force`) sharing the pose with ``J``;
        equals the generic composition of :class:`~pkmpipe.machine.base.Machine` (tests)."""
        xp = namespace(X, Xd, Xdd)
        P = self._pose(X)
        F = self._task_force(X, Xd, Xdd, with_gravity=True, pose=P)
        if self.has_contact:
            F = F + self.task_contact_force(Xd)
        J = self._jacobian(xp, P)
        tau = xp.linalg.solve(J.mT, F[..., None])[..., 0]
        return tau + self.joint_friction(_matvec(J, Xd))

    def period_derivatives(self) -> Any:
        """ALD's closed-form per-period AL derivatives
        (:func:`pkmpipe.ocp.stewart_derivatives.period_al_derivatives_stewart`), or ``None`` with
        a task contact force (not covered there: ALD then differentiates automatically)."""
        if self.has_contact:
            return None
        from pkmpipe.ocp.stewart_derivatives import period_al_derivatives_stewart

        return period_al_derivatives_stewart

    def static_forces(self, X: Any) -> Any:
        """Leg forces (N) holding the platform at rest at ``X``, shape ``(..., 6)``."""
        return self.inverse_dynamics(X, 0.0 * X, 0.0 * X)


def _skew(xp: Any, r: Any) -> Any:
    """``[r]×`` with ``[r]× a = r × a``, shape ``(..., 3) -> (..., 3, 3)``."""
    z = 0.0 * r[..., 0]
    return _mat3(
        xp,
        [[z, -r[..., 2], r[..., 1]], [r[..., 2], z, -r[..., 0]], [-r[..., 1], r[..., 0], z]],
    )


def _first(a: np.ndarray) -> tuple[Any, ...]:
    """Index of the first largest entry of ``a`` (the first ``True`` of a mask)."""
    return np.unravel_index(int(np.argmax(a)), a.shape)


def _idx(i: tuple[Any, ...]) -> str:
    """``[3, 1]`` for a numpy index tuple, ``''`` for a scalar pose."""
    return str([int(k) for k in i]) if i else ""


def _fmt(v: Any) -> str:
    return "(" + ", ".join(f"{float(x):.4g}" for x in np.ravel(v)) + ")"


# --- configuration defaults the design implies -------------------------------------------------

_V_LIN, _V_ANG = 0.2, 0.2  # m/s, rad/s
_A_LIN, _A_ANG = 10.0, 25.0  # m/s², rad/s²
_TAU = 8000.0  # N
_BOX_HALF = (0.25, 0.25, 0.10, 0.12, 0.12, 0.20)  # m, m, m, rad, rad, rad
#: The robustness sweep's plants (SPEC §11): the platform mass at these factors of the model's.
_PAYLOAD_FACTORS = (0.75, 0.875, 1.0, 1.125, 1.25)

#: Defaults of the configuration for ``machine.kind = "stewart"``, keyed by config section.
#:
#: - ``machine``: the :class:`Stewart` parameters (:data:`STEWART_SOURCE`), stroke and tilt limit
#:   included;
#: - ``workspace``: ``lower``/``upper`` in ``(x, y, z, phi, theta, psi)``, the home pose
#:   ``± (0.25 m, 0.25 m, 0.10 m, 0.12 rad, 0.12 rad, 0.20 rad)``: legs 2.59…3.73 m (inside the
#:   stroke by 0.09 m at least), tilt at most 9.7°, kappa 1.84…2.48;
#: - ``limits``: ``tau_min``/``tau_max`` ±8 kN per leg — the static forces over the box are
#:   1.5…6.6 kN, so the limits hold the platform at rest everywhere with at least 1.4 kN to
#:   spare; from rest they allow, along one axis alone, 2.2…7.0 m/s² in x and y, 2.3…10.7 m/s²
#:   in z and 5.2…20 rad/s² about the angles (worst…best pose of the box), so the forces bind
#:   before ``a_max`` (10 m/s², 25 rad/s²) almost everywhere, as in the paper; ``v_max`` 0.2 m/s
#:   and 0.2 rad/s per axis (the
#:   normalized cost makes the optimal cruise speed exceed ``v_max``, so it binds on long moves);
#:   ``kappa_max`` 10 (inactive in the box, like the paper's 50); periods, ``N`` and ``T_max`` as
#:   the paper's;
#: - ``train``: ``inputs = "state+goal"``: the 12 state coordinates and the goal's 6 (a six-axis
#:   move is not told by its current state alone);
#: - ``evaluate``: ``robustness_m_ee``, the plants' platform masses (:attr:`Stewart.payload_key`
#:   ``m_p``) at 0.75…1.25 of the model's 1217 kg, rounded to 1 kg (the 2-DOF defaults are an
#:   end effector's 150…250 kg).
#:
#: Measured with :func:`sampled_box` (5 levels per axis) on the default machine.
STEWART_DEFAULTS: dict[str, dict[str, object]] = {
    "machine": {
        "kind": Stewart.kind,
        **{f.name: getattr(Stewart(), f.name) for f in fields(Stewart) if f.init},
    },
    "workspace": {
        "lower": tuple(h0 - d for h0, d in zip(Stewart().home.tolist(), _BOX_HALF, strict=True)),
        "upper": tuple(h0 + d for h0, d in zip(Stewart().home.tolist(), _BOX_HALF, strict=True)),
    },
    "limits": {
        "tau_min": (-_TAU,) * 6,
        "tau_max": (_TAU,) * 6,
        "v_max": (_V_LIN,) * 3 + (_V_ANG,) * 3,
        "a_max": (_A_LIN,) * 3 + (_A_ANG,) * 3,
        "kappa_min": 1.0,
        "kappa_max": 10.0,
        "h_min": 0.005,
        "h_max": 0.7,
        "T_max": 10.0,
    },
    "problem": {"N": 20},
    # its optima cruise at the velocity limits with short ramps (start ALD there) and ride the
    # kinks of the velocity constraints' penalties (model them)
    "solver": {"initial": "cruise", "kink_band": 1e-2},
    "train": {"inputs": "state+goal"},
    "evaluate": {
        "robustness_m_ee": tuple(float(round(f * Stewart().m_p)) for f in _PAYLOAD_FACTORS)
    },
}


def sampled_box(lower: Any, upper: Any, levels: int = 5) -> np.ndarray:
    """A grid of ``levels`` values per coordinate over the box (corners, edge and face points
    included), shape ``(levels**6, 6)``."""
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    axes = [np.linspace(a, b, levels) for a, b in zip(lo, hi, strict=True)]
    return np.array(list(itertools.product(*axes)))


def check_workspace(
    machine: Stewart, lower: Any, upper: Any, field: str = "workspace", levels: int = 5
) -> None:
    """Check that a box of poses lies inside the tilt limit and the leg strokes.

    The tilt bound is exact (``cos phi cos theta`` is least at the largest ``|phi|``,
    ``|theta|``); the strokes are checked on :func:`sampled_box` (``levels`` per axis: corners,
    edges, faces and inner points) — a sampled check, not a bound. Raises :class:`ConfigError`
    naming ``{field}.lower`` / ``{field}.upper``.
    """
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    names = machine.task_names
    for arr, side in ((lo, "lower"), (hi, "upper")):
        if arr.shape != (machine.n_dof,) or not np.all(np.isfinite(arr)):
            raise ConfigError(f"{field}.{side} = {arr.tolist()} must be {machine.n_dof} numbers")
    for i, name in enumerate(names):
        if not lo[i] < hi[i]:
            raise ConfigError(
                f"{field}.upper[{i}] ({name}) = {hi[i]} must exceed {field}.lower[{i}] = {lo[i]}"
            )
    worst = [max(abs(lo[i]), abs(hi[i])) for i in (3, 4)]
    tilt = math.acos(math.cos(worst[0]) * math.cos(worst[1]))
    if tilt >= machine.tilt_max:
        raise ConfigError(
            f"{field}.lower/upper allow phi, theta up to ±{worst[0]:.4g}, ±{worst[1]:.4g} rad: "
            f"tilt {math.degrees(tilt):.2f}° reaches machine.tilt_max = "
            f"{math.degrees(machine.tilt_max):.2f}°"
        )
    grid = sampled_box(lo, hi, levels)
    l = machine.leg_lengths(grid)
    for bad, side, limit in (
        (l < machine.l_min, "l_min", machine.l_min),
        (l > machine.l_max, "l_max", machine.l_max),
    ):
        if np.any(bad):
            j = _first(bad)
            raise ConfigError(
                f"{field}.lower/upper = {lo.tolist()} / {hi.tolist()} contains pose "
                f"{_fmt(grid[j[0]])} whose leg {j[1] + 1} length {float(l[j]):.4f} m is beyond "
                f"machine.{side} = {limit} m: shrink the box"
            )
