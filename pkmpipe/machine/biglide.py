"""The paper's machine (SPEC §1–2), ``machine.kind = "biglide"``: a 2-DOF planar biglide.

Two sliders on vertical rails at ``x = ±R`` carry parallelogram legs of length ``L`` to an EE of
half-width ``r``; task coordinates ``X = (x, y)`` (m), joints ``q = (y1, y2)`` (m), actuator forces
``tau = (tau1, tau2)`` (N). The closed forms live in :mod:`pkmpipe.machine.kinematics` and
:mod:`pkmpipe.machine.dynamics` (functions of this object's parameters); this class puts them
behind the :class:`~pkmpipe.machine.base.Machine` interface, with the machine's fast paths:
the closed-form inverse and forward dynamics, and ALD's closed-form per-period derivatives
(:mod:`pkmpipe.ocp.period_derivatives`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from pkmpipe.exceptions import ConfigError
from pkmpipe.machine import dynamics as dyn
from pkmpipe.machine import kinematics as kin
from pkmpipe.machine._array import namespace
from pkmpipe.machine.base import Machine

Pair = tuple[float, float]

#: Defaults of the other configuration sections for this kind: none, the sections' own
#: defaults are the paper's (SPEC §4).
BIGLIDE_DEFAULTS: dict[str, dict[str, Any]] = {}


@dataclass(frozen=True)
class Biglide(Machine):
    """Geometry (m), masses (kg), gravity (m/s²), friction and contact parameters (SPEC §1–2).

    ``r`` EE half-width, ``R`` rail half-distance, ``L`` leg length; ``m_ee`` EE, ``m_leg`` each
    leg (uniform rod), ``m_s`` each slider; ``g_y`` in-plane gravity (0: horizontal machine);
    joint friction ``F_v`` (N·s/m), ``F_c`` (N), ``eps_f`` (m/s); task contact ``C_v``, ``C_d`` and
    its decoupling gains ``C_dec`` (per axis).
    """

    kind: ClassVar[str] = "biglide"
    task_names: ClassVar[tuple[str, ...]] = ("x", "y")
    velocity_names: ClassVar[tuple[str, ...]] = ("xd", "yd")
    task_units: ClassVar[tuple[str, ...]] = ("m", "m")
    joint_names: ClassVar[tuple[str, ...]] = ("q1", "q2")
    joint_units: ClassVar[tuple[str, ...]] = ("m", "m")
    actuator_names: ClassVar[tuple[str, ...]] = ("tau1", "tau2")
    actuator_units: ClassVar[tuple[str, ...]] = ("N", "N")

    r: float = 0.75
    R: float = 1.2030
    L: float = 1.9725
    m_ee: float = 200.0
    m_leg: float = 570.5
    m_s: float = 70.0
    g_y: float = 0.0
    F_v: float = 150.0
    F_c: float = 25.0
    eps_f: float = 0.005
    C_v: Pair = (0.0, 0.0)
    C_d: Pair = (0.0, 0.0)
    C_dec: Pair = (0.0, 0.0)

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first parameter that is not allowed."""
        for name in ("r", "R", "L", "m_ee", "eps_f"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"machine.{name} = {value} is not allowed: it must be > 0")
        for name in ("m_leg", "m_s", "F_v", "F_c"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"machine.{name} = {value} is not allowed: it must be >= 0")
        if not math.isfinite(self.g_y):
            raise ConfigError(f"machine.g_y = {self.g_y} is not allowed: expected a finite number")
        for name in ("C_v", "C_d", "C_dec"):
            for i, value in enumerate(getattr(self, name)):
                if not math.isfinite(value):
                    raise ConfigError(
                        f"machine.{name}[{i}] = {value} is not allowed: expected a finite number"
                    )
        if self.R <= self.r:
            raise ConfigError(
                f"machine.R = {self.R} must exceed machine.r = {self.r} (rails outside the EE)"
            )

    @functools.cached_property
    def has_contact(self) -> bool:
        """True where the task-space contact force is not identically zero (asked on every
        dynamics call: computed once)."""
        return any(c != 0.0 for c in (*self.C_v, *self.C_d))

    # --- kinematics ---------------------------------------------------------------------------

    def inverse_kinematics(self, X: Any) -> Any:
        return kin.inverse_kinematics(X, self)

    def forward_kinematics(self, q: Any) -> Any:
        return kin.forward_kinematics(q, self)

    def jacobian(self, X: Any) -> Any:
        return kin.jacobian(X[..., 0], self)

    def jacobian_derivative(self, X: Any, Xd: Any) -> Any:
        return kin.jacobian_dx(X[..., 0], self) * Xd[..., 0, None, None]

    def condition_number(self, X: Any) -> Any:
        return kin.condition_number(X[..., 0], self)

    def reach_margin(self, X: Any) -> Any:
        """``L - max |a_i|`` (m): positive where both legs reach (``|a_i| < L``)."""
        xp = namespace(X)
        a1, a2 = kin.leg_offsets(X[..., 0], self)
        return self.L - xp.maximum(abs(a1), abs(a2))

    def box_violation(self, lower: Any, upper: Any) -> tuple[float, Any]:
        """Exact: ``|a_i|`` is convex in ``x``, so its largest value over the box sits on the
        side ``x = x_min`` or ``x = x_max``."""
        lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]]])
        margin = np.asarray(self.reach_margin(corners))
        worst = int(np.argmin(margin))
        return float(margin[worst]), corners[worst]

    def joint_velocity(self, X: Any, Xd: Any) -> Any:
        return kin.joint_velocity(X[..., 0], Xd, self)

    # --- dynamics -----------------------------------------------------------------------------

    def mass_matrix(self, X: Any) -> Any:
        return dyn.mass_matrix(X[..., 0], self)

    def coriolis(self, X: Any, Xd: Any) -> Any:
        return dyn.coriolis(X, Xd, self)

    def gravity(self, X: Any) -> Any:
        return dyn.gravity(X, self)

    def joint_friction(self, qd: Any) -> Any:
        return dyn.joint_friction(qd, self)

    def friction_bound(self, qd: Any) -> Any:
        """``F_c + F_v q̇`` (the dry part at its limit)."""
        return self.F_c + self.F_v * qd

    def task_contact_force(self, Xd: Any) -> Any:
        return dyn.task_contact_force(Xd, self)

    def decoupled_acceleration(self, Xd: Any, v: Any) -> Any:
        return dyn.decoupled_acceleration(Xd, v, self)

    def kinetic_energy(self, X: Any, Xd: Any) -> Any:
        return dyn.kinetic_energy(X, Xd, self)

    def task_to_actuator(self, X: Any, F: Any) -> Any:
        return dyn.solve_transpose_jacobian(namespace(X, F), X[..., 0], F, self)

    def inverse_dynamics(self, X: Any, Xd: Any, Xdd: Any) -> Any:
        return dyn.inverse_dynamics(X, Xd, Xdd, self)

    def forward_dynamics(self, X: Any, Xd: Any, tau: Any) -> Any:
        return dyn.forward_dynamics(X, Xd, tau, self)

    def decoupling_force(self, X: Any, Xd: Any, v: Any) -> Any:
        return dyn.decoupling_force(X, Xd, v, self)

    def period_derivatives(self) -> Any:
        from pkmpipe.ocp.period_derivatives import period_al_derivatives

        return period_al_derivatives
