"""The machine interface (SPEC §12): what every stage may ask of a parallel kinematic machine.

A machine is an immutable object holding its physical parameters (geometry, masses, friction,
gravity). Its methods are pure functions of arrays, batched over leading axes, that run on
numpy arrays and torch tensors alike (autograd passes through); the namespace of the
arguments picks the backend (:func:`pkmpipe.machine._array.namespace`). Limits that belong
to the problem (workspace box, force limits, velocity limits, conditioning limit) live in the
configuration, not here; a machine gives the names, units and sizes they are laid out by.

In the configuration, a machine is the ``[machine]`` section: a frozen dataclass whose fields
are its ``machine.*`` keys (``machine.kind`` picks the class, :mod:`pkmpipe.machine.registry`),
with a ``validate()`` that raises :class:`~pkmpipe.exceptions.ConfigError` naming the field.

Shapes: ``n = n_dof`` task coordinates ``X``, ``n_act`` actuators (square machines:
``n_act == n``). ``X, Xd, Xdd`` are ``(..., n)``; joint vectors ``q, qd`` and actuator forces
``tau`` are ``(..., n_act)``; ``J`` is ``(..., n_act, n)`` with ``q̇ = J Ẋ``; ``M`` is
``(..., n, n)``. Units are those of :attr:`task_units`, :attr:`joint_units` and
:attr:`actuator_units` (SI: m, rad, N, N·m).

The dynamics in task coordinates are ``M(X) Ẍ + c(X, Ẋ) + G(X) + f_c(Ẋ) = Jᵀ (tau - tau_f(J Ẋ))``
(SPEC §2, eq. 6), so the decoupling law (SPEC §3) turns every machine into ``Ẍ = v``. The
generic :meth:`inverse_dynamics` and :meth:`forward_dynamics` below compose the abstract
pieces; a machine may override them with a faster closed form (checked against the
composition by its tests).
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

from pkmpipe.machine._array import namespace, solve


class Machine(abc.ABC):
    """A parallel kinematic machine: kinematics and rigid-body dynamics in task coordinates."""

    #: ``machine.kind`` that selects this machine.
    kind: ClassVar[str]
    #: Task coordinates, their time derivatives and units, e.g. ``("x", "y")``,
    #: ``("xd", "yd")``, ``("m", "m")``; angles in rad.
    task_names: ClassVar[tuple[str, ...]]
    velocity_names: ClassVar[tuple[str, ...]]
    task_units: ClassVar[tuple[str, ...]]
    #: Actuated joints and their units (``m`` prismatic, ``rad`` revolute).
    joint_names: ClassVar[tuple[str, ...]]
    joint_units: ClassVar[tuple[str, ...]]
    #: Actuator forces and their units (``N`` prismatic, ``N·m`` revolute).
    actuator_names: ClassVar[tuple[str, ...]]
    actuator_units: ClassVar[tuple[str, ...]]
    #: The field holding the payload's mass (kg) and the joint-friction coefficients: what a
    #: plant that differs from its model varies (SPEC §11, the robustness sweep).
    payload_key: ClassVar[str] = "m_ee"
    friction_keys: ClassVar[tuple[str, ...]] = ("F_v", "F_c")

    @property
    def n_dof(self) -> int:
        """Task dimension ``n``."""
        return len(self.task_names)

    @property
    def n_act(self) -> int:
        """Number of actuators."""
        return len(self.actuator_names)

    # --- kinematics ---------------------------------------------------------------------------

    @abc.abstractmethod
    def inverse_kinematics(self, X: Any) -> Any:
        """Actuated joint positions ``q`` ``(..., n_act)`` of poses ``X`` ``(..., n)``, in the
        machine's fixed working/assembly mode. Raises
        :class:`~pkmpipe.exceptions.KinematicsError` (numpy input) where a pose is out of reach."""

    @abc.abstractmethod
    def forward_kinematics(self, q: Any) -> Any:
        """Poses ``X`` ``(..., n)`` of joint positions ``q`` ``(..., n_act)`` in the machine's
        assembly mode (numpy). Raises :class:`~pkmpipe.exceptions.KinematicsError` where none."""

    @abc.abstractmethod
    def jacobian(self, X: Any) -> Any:
        """``J(X)`` ``(..., n_act, n)`` with ``q̇ = J Ẋ``."""

    @abc.abstractmethod
    def jacobian_derivative(self, X: Any, Xd: Any) -> Any:
        """``dJ/dt = Σ_i (∂J/∂X_i) Ẋ_i`` ``(..., n_act, n)``, so that ``q̈ = J Ẍ + J̇ Ẋ``."""

    @abc.abstractmethod
    def condition_number(self, X: Any) -> Any:
        """2-norm condition number ``kappa`` ``(...)`` of the (scaled) Jacobian; infinite at a
        singularity. Spatial machines scale the angular columns by a documented length."""

    def inverse_condition_number(self, X: Any) -> Any:
        """Signed ``1/kappa`` ``(...)``: ``1/kappa`` in the machine's assembly mode, negative in
        the other, passing through zero continuously at the type-2 singularity between them,
        so that ``kappa <= kappa_max`` *in the chosen mode* reads ``this >= 1/kappa_max``. The
        default, ``1/kappa``, suits machines whose box holds one assembly mode only."""
        return 1.0 / self.condition_number(X)

    @abc.abstractmethod
    def reach_margin(self, X: Any) -> Any:
        """Signed distance-like margin ``(...)`` to the boundary of the reachable region in the
        chosen mode: ``> 0`` reachable, ``<= 0`` not (numpy or torch, no exception)."""

    def joint_velocity(self, X: Any, Xd: Any) -> Any:
        """``q̇ = J(X) Ẋ`` ``(..., n_act)``."""
        return (self.jacobian(X) @ Xd[..., None])[..., 0]

    @property
    def angular_axes(self) -> tuple[bool, ...]:
        """Which task coordinates are angles (unit ``rad``); their limits are angular ones."""
        return tuple(u == "rad" for u in self.task_units)

    def box_violation(self, lower: Any, upper: Any) -> tuple[float, Any]:
        """The least :meth:`reach_margin` over the box ``lower <= X <= upper`` (each ``(n,)``)
        and a pose ``(n,)`` where it is attained, by sampling a grid of the box (9 points per
        axis up to ``n = 3``, 5 beyond, corners and faces included). A machine whose reach has a
        closed form over boxes may override it with the exact minimum."""
        import numpy as np

        lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        k = 9 if lo.size <= 3 else 5
        axes = [np.linspace(a, b, k) for a, b in zip(lo, hi, strict=True)]
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, lo.size)
        margin = np.asarray(self.reach_margin(grid), dtype=float)
        margin = np.where(np.isfinite(margin), margin, -np.inf)
        worst = int(np.argmin(margin))
        return float(margin[worst]), grid[worst]

    def task_to_actuator(self, X: Any, F: Any) -> Any:
        """``J^{-T} F`` ``(..., n_act)``: the actuator forces that balance a task wrench ``F``
        ``(..., n)`` at ``X`` (friction aside)."""
        xp = namespace(X, F)
        return solve(xp, self.jacobian(X).mT, F[..., None])[..., 0]

    def friction_bound(self, qd: Any) -> Any:
        """An upper bound of ``|tau_f|`` ``(..., n_act)`` at joint speeds up to ``|q̇| <= qd``
        (``qd >= 0``): ``|tau_f(qd)|`` for a friction law that grows with the speed."""
        return abs(self.joint_friction(qd))

    # --- dynamics -----------------------------------------------------------------------------

    @abc.abstractmethod
    def mass_matrix(self, X: Any) -> Any:
        """Task-space mass matrix ``M(X)`` ``(..., n, n)``, symmetric positive definite."""

    @abc.abstractmethod
    def coriolis(self, X: Any, Xd: Any) -> Any:
        """Centrifugal/Coriolis force ``c(X, Ẋ) = C(X, Ẋ) Ẋ`` ``(..., n)`` of Lagrange's
        equations for ``T = ½ Ẋᵀ M(X) Ẋ``."""

    @abc.abstractmethod
    def gravity(self, X: Any) -> Any:
        """Generalized gravity force ``G(X) = ∂V/∂X`` ``(..., n)``."""

    @abc.abstractmethod
    def joint_friction(self, qd: Any) -> Any:
        """Actuator friction ``tau_f(q̇)`` ``(..., n_act)`` (viscous + smoothed dry)."""

    @abc.abstractmethod
    def task_contact_force(self, Xd: Any) -> Any:
        """Task-space contact force ``f_c(Ẋ)`` ``(..., n)`` (zero unless configured)."""

    def decoupled_acceleration(self, Xd: Any, v: Any) -> Any:
        """``Ẍ = v - C_dec f_c(Ẋ)`` (eq. 19); ``v`` where the machine has no such term."""
        return v

    @property
    def has_contact(self) -> bool:
        """Whether :meth:`task_contact_force` may be non-zero (conservatively true unless a
        machine knows better): the rollout of a non-exact integrator then runs step by step."""
        return True

    @property
    def decoupled_contact(self) -> bool:
        """Whether the decoupled dynamics carry a contact term, ``Ẍ = v - C_dec f_c(Ẋ)`` with
        ``C_dec f_c`` not identically zero (then no exact step ``X + h Ẋ + ½ h² v`` exists).
        Default: never where :meth:`decoupled_acceleration` is not overridden; else, for a
        machine with the gains ``C_dec`` (SPEC §3), where some gain and the contact are
        non-zero; else always (conservative)."""
        if type(self).decoupled_acceleration is Machine.decoupled_acceleration:
            return False
        gains = getattr(self, "C_dec", None)
        if gains is not None:
            return self.has_contact and any(c != 0.0 for c in gains)
        return True

    def kinetic_energy(self, X: Any, Xd: Any) -> Any:
        """``T = ½ Ẋᵀ M Ẋ`` ``(...)``."""
        return 0.5 * ((self.mass_matrix(X) @ Xd[..., None])[..., 0] * Xd).sum(-1)

    def task_force(self, X: Any, Xd: Any, Xdd: Any) -> Any:
        """``F = M Ẍ + c + G + f_c`` ``(..., n)``: the task wrench the actuators must supply."""
        M = self.mass_matrix(X)
        return (
            (M @ Xdd[..., None])[..., 0]
            + self.coriolis(X, Xd)
            + self.gravity(X)
            + self.task_contact_force(Xd)
        )

    def inverse_dynamics(self, X: Any, Xd: Any, Xdd: Any) -> Any:
        """Actuator forces ``tau = J^{-T} F + tau_f(J Ẋ)`` ``(..., n_act)`` (eq. 6)."""
        xp = namespace(X, Xd, Xdd)
        J = self.jacobian(X)
        F = self.task_force(X, Xd, Xdd)
        tau = solve(xp, J.mT, F[..., None])[..., 0]
        return tau + self.joint_friction((J @ Xd[..., None])[..., 0])

    def forward_dynamics(self, X: Any, Xd: Any, tau: Any) -> Any:
        """``Ẍ = M^{-1} (Jᵀ (tau - tau_f) - c - G - f_c)`` ``(..., n)``."""
        xp = namespace(X, Xd, tau)
        J = self.jacobian(X)
        t = tau - self.joint_friction((J @ Xd[..., None])[..., 0])
        rhs = (
            (J.mT @ t[..., None])[..., 0]
            - self.coriolis(X, Xd)
            - self.gravity(X)
            - self.task_contact_force(Xd)
        )
        return solve(xp, self.mass_matrix(X), rhs[..., None])[..., 0]

    def decoupling_force(self, X: Any, Xd: Any, v: Any) -> Any:
        """Forces of the decoupling law (Theorem 1) for the new control ``v`` ``(..., n_act)``."""
        return self.inverse_dynamics(X, Xd, self.decoupled_acceleration(Xd, v))

    def control_for_force(self, X: Any, Xd: Any, tau: Any) -> Any:
        """The new control ``v`` ``(..., n)`` whose decoupling law applies ``tau``:
        ``v = Ẍ + C_dec f_c(Ẋ)`` with ``Ẍ`` the forward dynamics of ``tau``, so that
        ``decoupling_force(X, Ẋ, v) = tau``."""
        acc = self.forward_dynamics(X, Xd, tau)
        if not self.decoupled_contact:
            return acc
        return acc - self.decoupled_acceleration(Xd, 0.0 * Xd)

    # --- fast paths -----------------------------------------------------------------------------

    def period_derivatives(self) -> Any:
        """The machine's closed-form value, gradient and Hessian of ALD's per-period
        augmented-Lagrangian block (the signature of
        :func:`pkmpipe.ocp.period_derivatives.period_al_derivatives`, the biglide's;
        :func:`pkmpipe.ocp.stewart_derivatives.period_al_derivatives_stewart`, the Stewart
        platform's), or ``None``: ALD then
        differentiates the block automatically (:mod:`pkmpipe.ocp.period_autodiff`), exactly."""
        return None

    def period_row_derivatives(self) -> Any:
        """:meth:`period_derivatives` that also returns the inequality rows' Jacobians in their
        period's variables (the signature of
        :func:`pkmpipe.ocp.stewart_derivatives.period_al_row_derivatives_stewart`), or ``None``:
        ALD then takes the gradients of the kinks (:mod:`pkmpipe.ald.kinks`) by reverse mode."""
        return None
