"""Dynamics (SPEC §2–3): mass matrix, Coriolis, gravity, friction, inverse/forward, decoupling.

The references are computed here, independently of ``pkmpipe.machine.dynamics``: the kinetic
energy from the body velocities (slider velocities by finite differences of the IK), the
potential from the heights of the body centres, the Euler–Lagrange equations by torch autograd
of the Lagrangian, and the power balance along a smooth motion.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import simpson

from pkmpipe.config import MachineConfig
from pkmpipe.machine import (
    coriolis,
    decoupling_force,
    forward_dynamics,
    gravity,
    inverse_dynamics,
    inverse_kinematics,
    jacobian,
    joint_friction,
    joint_velocity,
    kinetic_energy,
    mass_matrix,
    mass_matrix_dx,
    task_contact_force,
)
from pkmpipe.machine.dynamics import decoupled_acceleration

G_Y = -9.81
DEFAULT = MachineConfig()
CONTACT = dataclasses.replace(DEFAULT, C_v=(30.0, 40.0), C_d=(5.0, 5.0))
GRAVITY = dataclasses.replace(DEFAULT, g_y=G_Y)
BOTH = dataclasses.replace(CONTACT, g_y=G_Y)
DECOUPLED = dataclasses.replace(BOTH, C_dec=(0.01, 0.02))
MACHINES = {"default": DEFAULT, "contact": CONTACT, "gravity": GRAVITY, "all": DECOUPLED}


# --- independent references ---------------------------------------------------------------------


def workspace_states(rng: np.random.Generator, n: int, speed: float = 0.5, acc: float = 2.0):
    """``n`` random states ``(X, Ẋ, Ẍ)`` with ``X`` in the default workspace box."""
    X = np.stack([rng.uniform(-0.8, 0.8, n), rng.uniform(-1.72, -0.72, n)], axis=-1)
    return X, rng.uniform(-speed, speed, (n, 2)), rng.uniform(-acc, acc, (n, 2))


def slider_velocity_fd(X: np.ndarray, Xd: np.ndarray, m: MachineConfig) -> np.ndarray:
    """``ẏ_i`` by central differences of the IK along ``Ẋ``, shape ``(..., 2)``."""
    h = 1e-6
    return (inverse_kinematics(X + h * Xd, m) - inverse_kinematics(X - h * Xd, m)) / (2 * h)


def slider_velocity_cs(X: np.ndarray, Xd: np.ndarray, m: MachineConfig) -> np.ndarray:
    """``ẏ_i`` exact to round-off: complex step on the IK ``y_i = y + √(L² - a_i²)``."""
    h = 1e-30
    Z = X + 1j * h * Xd
    x, y = Z[..., 0], Z[..., 1]
    a1, a2 = x + m.r - m.R, x - m.r + m.R
    q = np.stack([y + np.sqrt(m.L**2 - a1**2), y + np.sqrt(m.L**2 - a2**2)], axis=-1)
    return q.imag / h


def kinetic_energy_of_bodies(
    X: np.ndarray, Xd: np.ndarray, m: MachineConfig, slider_velocity=slider_velocity_fd
) -> np.ndarray:
    """Sum of the bodies' kinetic energies (J), from their own velocities.

    EE: point mass with velocity ``Ẋ``. Leg i: uniform rod whose end ``A_i`` moves with ``Ẋ``
    (constant EE orientation) and end ``B_i`` with the slider, ``(0, ẏ_i)``:
    ``(m/6)(|v_A|² + v_A·v_B + |v_B|²)``. Slider i: point mass with velocity ``(0, ẏ_i)``.
    """
    qd = slider_velocity(X, Xd, m)
    vA2 = (Xd**2).sum(-1)
    T = 0.5 * m.m_ee * vA2
    for i in range(2):
        vB = np.stack([np.zeros_like(qd[..., i]), qd[..., i]], axis=-1)
        T = T + m.m_leg / 6.0 * (vA2 + (Xd * vB).sum(-1) + (vB**2).sum(-1))
        T = T + 0.5 * m.m_s * qd[..., i] ** 2
    return T


def potential_of_bodies(X: np.ndarray, m: MachineConfig) -> np.ndarray:
    """Gravitational potential (J), bodies' masses at their centres, ``V = -g_y Σ m_b y_b``."""
    y = X[..., 1]
    q = inverse_kinematics(X, m)
    heights = m.m_ee * y
    for i in range(2):
        heights = heights + m.m_leg * 0.5 * (y + q[..., i]) + m.m_s * q[..., i]
    return -m.g_y * heights


def contact_force_ref(Xd: np.ndarray, m: MachineConfig) -> np.ndarray:
    """``C_v Ẋ + C_d (2/π) atan(Ẋ/eps_f)`` written out."""
    return np.asarray(m.C_v) * Xd + np.asarray(m.C_d) * (2 / np.pi) * np.arctan(Xd / m.eps_f)


def friction_ref(qd: np.ndarray, m: MachineConfig) -> np.ndarray:
    return m.F_v * qd + m.F_c * (2 / np.pi) * np.arctan(qd / m.eps_f)


def torch_lagrangian_terms(m: MachineConfig):
    """``(EL_T, dV/dX)`` by autograd: ``EL_T = d/dt ∂T/∂Ẋ - ∂T/∂X`` given ``(X, Ẋ, Ẍ)``.

    ``T`` from the body velocities, with its own IK (``y_i = y + sqrt(L² - a_i²)``) and slider
    velocities by autograd of it; nothing from ``pkmpipe.machine.dynamics``.
    """

    def ik(X):
        x, y = X[0], X[1]
        a1, a2 = x + m.r - m.R, x - m.r + m.R
        return torch.stack([y + torch.sqrt(m.L**2 - a1**2), y + torch.sqrt(m.L**2 - a2**2)])

    def T(X, Xd):
        qd = torch.func.jacrev(ik)(X) @ Xd
        vA2 = (Xd**2).sum()
        total = 0.5 * m.m_ee * vA2
        for i in range(2):
            total = total + m.m_leg / 6.0 * (vA2 + Xd[1] * qd[i] + qd[i] ** 2)
            total = total + 0.5 * m.m_s * qd[i] ** 2
        return total

    def V(X):
        q = ik(X)
        return -m.g_y * (m.m_ee * X[1] + (m.m_leg * 0.5 * (X[1] + q) + m.m_s * q).sum())

    dT_dXd = torch.func.grad(T, argnums=1)
    dT_dX = torch.func.grad(T, argnums=0)

    def el_T(X, Xd, Xdd):
        # d/dt ∂T/∂Ẋ = (∂/∂X ∂T/∂Ẋ) Ẋ + (∂/∂Ẋ ∂T/∂Ẋ) Ẍ
        d_dX, d_dXd = torch.func.jacrev(dT_dXd, argnums=(0, 1))(X, Xd)
        return d_dX @ Xd + d_dXd @ Xdd - dT_dX(X, Xd)

    return torch.func.vmap(el_T), torch.func.vmap(torch.func.grad(V))


# --- mass matrix --------------------------------------------------------------------------------


def test_mass_matrix_matches_kinetic_energy_of_bodies(machine, rng):
    X, Xd, _ = workspace_states(rng, 300)
    T_ref = kinetic_energy_of_bodies(X, Xd, machine)
    M = mass_matrix(X[..., 0], machine)
    T_M = 0.5 * np.einsum("ni,nij,nj->n", Xd, M, Xd)
    np.testing.assert_allclose(T_M, T_ref, rtol=1e-8)
    np.testing.assert_allclose(kinetic_energy(X, Xd, machine), T_ref, rtol=1e-8)


def test_mass_matrix_entries_by_polarization(rng):
    # every entry of M, recovered from T(e1), T(e2), T(e1 + e2); another geometry and masses
    m = MachineConfig(r=0.4, R=1.0, L=2.3, m_ee=120.0, m_leg=300.0, m_s=45.0)
    X, _, _ = workspace_states(rng, 50)
    e1, e2 = np.broadcast_to([1.0, 0.0], X.shape), np.broadcast_to([0.0, 1.0], X.shape)
    T1, T2 = kinetic_energy_of_bodies(X, e1, m), kinetic_energy_of_bodies(X, e2, m)
    T12 = kinetic_energy_of_bodies(X, e1 + e2, m)
    M = mass_matrix(X[..., 0], m)
    np.testing.assert_allclose(M[:, 0, 0], 2 * T1, rtol=1e-8)
    np.testing.assert_allclose(M[:, 1, 1], 2 * T2, rtol=1e-8)
    np.testing.assert_allclose(M[:, 0, 1], T12 - T1 - T2, rtol=1e-7, atol=1e-6)
    np.testing.assert_array_equal(M[:, 0, 1], M[:, 1, 0])


def test_mass_matrix_is_positive_definite_and_hand_value_at_centre(machine):
    x = np.linspace(-0.8, 0.8, 201)
    assert np.all(np.linalg.eigvalsh(mass_matrix(x, machine)) > 0)
    # x = 0: p = -q, so M12 = 0 and M11 = m_ee + 2 m_leg/3 + 2 (m_s + m_leg/3) p²
    m = machine
    p2 = (m.R - m.r) ** 2 / (m.L**2 - (m.R - m.r) ** 2)
    M0 = mass_matrix(np.array(0.0), m)
    expected = [
        [m.m_ee + 2 * m.m_leg / 3 + 2 * (m.m_s + m.m_leg / 3) * p2, 0.0],
        [0.0, m.m_ee + 2 * m.m_s + 2 * m.m_leg],
    ]
    np.testing.assert_allclose(M0, expected, rtol=1e-14, atol=1e-10)


def test_mass_matrix_dx_matches_finite_differences(machine, rng):
    x = rng.uniform(-0.8, 0.8, 200)
    h = 1e-6
    fd = (mass_matrix(x + h, machine) - mass_matrix(x - h, machine)) / (2 * h)
    np.testing.assert_allclose(mass_matrix_dx(x, machine), fd, rtol=1e-6, atol=1e-4)


# --- Coriolis and gravity: Euler–Lagrange by autograd ------------------------------------------


@pytest.mark.parametrize("name", ["default", "gravity"])
def test_lagrange_equations_by_autograd(name, rng):
    m = MACHINES[name]
    X, Xd, Xdd = workspace_states(rng, 40)
    el_T, dV = torch_lagrangian_terms(m)
    t = [torch.from_numpy(a) for a in (X, Xd, Xdd)]
    F_ref = (el_T(*t) + dV(t[0])).numpy()
    M = mass_matrix(X[..., 0], m)
    F = np.einsum("nij,nj->ni", M, Xdd) + coriolis(X, Xd, m) + gravity(X, m)
    np.testing.assert_allclose(F, F_ref, rtol=1e-10, atol=1e-8)
    # the Coriolis term alone: Ẍ = 0
    c_ref = el_T(t[0], t[1], torch.zeros_like(t[2])).numpy()
    np.testing.assert_allclose(coriolis(X, Xd, m), c_ref, rtol=1e-10, atol=1e-9)


def test_coriolis_is_quadratic_in_velocity(machine, rng):
    X, Xd, _ = workspace_states(rng, 20)
    np.testing.assert_allclose(coriolis(X, 3.0 * Xd, machine), 9.0 * coriolis(X, Xd, machine))
    np.testing.assert_array_equal(coriolis(X, 0.0 * Xd, machine), 0.0)


def test_gravity_is_gradient_of_potential(rng):
    X, _, _ = workspace_states(rng, 200)
    h = 1e-6
    grad = np.empty_like(X)
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        grad[:, j] = (potential_of_bodies(X + e, GRAVITY) - potential_of_bodies(X - e, GRAVITY)) / (
            2 * h
        )
    np.testing.assert_allclose(gravity(X, GRAVITY), grad, rtol=1e-7, atol=1e-5)
    # the static vertical load: total weight of all bodies
    total = GRAVITY.m_ee + 2 * GRAVITY.m_leg + 2 * GRAVITY.m_s
    np.testing.assert_allclose(gravity(X, GRAVITY)[:, 1], -G_Y * total, rtol=1e-14)


def test_gravity_is_zero_by_default(machine, rng):
    X, _, _ = workspace_states(rng, 10)
    assert machine.g_y == 0.0
    np.testing.assert_array_equal(gravity(X, machine), 0.0)


# --- power balance ------------------------------------------------------------------------------


def _sinusoid(t: np.ndarray):
    """A smooth motion inside the workspace box: ``X(t), Ẋ(t), Ẍ(t)``."""
    w1, w2, ph = 1.3, 0.9, 0.4
    X = np.stack([0.1 + 0.6 * np.sin(w1 * t), -1.2 + 0.4 * np.sin(w2 * t + ph)], axis=-1)
    Xd = np.stack([0.6 * w1 * np.cos(w1 * t), 0.4 * w2 * np.cos(w2 * t + ph)], axis=-1)
    Xdd = np.stack([-0.6 * w1**2 * np.sin(w1 * t), -0.4 * w2**2 * np.sin(w2 * t + ph)], axis=-1)
    return X, Xd, Xdd


@pytest.mark.parametrize("name", ["default", "contact", "gravity", "all"])
def test_power_balance_pointwise(name):
    m = dataclasses.replace(MACHINES[name], C_dec=(0.0, 0.0))
    t = np.linspace(0.0, 6.0, 601)
    X, Xd, Xdd = _sinusoid(t)
    tau = inverse_dynamics(X, Xd, Xdd, m)
    qd = slider_velocity_cs(X, Xd, m)
    dt = 1e-4

    def energy(s):
        Xs, Xds, _ = _sinusoid(s)
        return kinetic_energy_of_bodies(Xs, Xds, m, slider_velocity_cs) + potential_of_bodies(Xs, m)

    dE = (energy(t + dt) - energy(t - dt)) / (2 * dt)
    lhs = (tau * qd).sum(-1)
    rhs = dE + (friction_ref(qd, m) * qd).sum(-1) + (contact_force_ref(Xd, m) * Xd).sum(-1)
    scale = np.abs(lhs).max()
    assert scale > 10.0  # a real motion, not a trivial one
    np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("name", ["default", "all"])
def test_power_balance_integrated(name):
    m = dataclasses.replace(MACHINES[name], C_dec=(0.0, 0.0))
    t0, t1 = 0.0, 6.0
    t = np.linspace(t0, t1, 60001)
    X, Xd, Xdd = _sinusoid(t)
    qd = joint_velocity(X[..., 0], Xd, m)
    tau = inverse_dynamics(X, Xd, Xdd, m)
    work = simpson((tau * qd).sum(-1), x=t)
    dissipated = simpson(
        (friction_ref(qd, m) * qd).sum(-1) + (contact_force_ref(Xd, m) * Xd).sum(-1), x=t
    )
    E = kinetic_energy_of_bodies(X[[0, -1]], Xd[[0, -1]], m) + potential_of_bodies(X[[0, -1]], m)
    scale = simpson(np.abs((tau * qd).sum(-1)), x=t)
    assert abs(work - dissipated - (E[1] - E[0])) < 1e-6 * scale


# --- inverse / forward dynamics -----------------------------------------------------------------


@pytest.mark.parametrize("name", list(MACHINES))
def test_inverse_dynamics_matches_equation_6(name, rng):
    m = MACHINES[name]
    X, Xd, Xdd = workspace_states(rng, 100)
    J = jacobian(X[..., 0], m)
    F = (
        np.einsum("nij,nj->ni", mass_matrix(X[..., 0], m), Xdd)
        + coriolis(X, Xd, m)
        + gravity(X, m)
        + contact_force_ref(Xd, m)
    )
    tau_ref = np.linalg.solve(np.swapaxes(J, -1, -2), F[..., None])[..., 0]
    tau_ref = tau_ref + friction_ref(np.einsum("nij,nj->ni", J, Xd), m)
    np.testing.assert_allclose(inverse_dynamics(X, Xd, Xdd, m), tau_ref, rtol=1e-10, atol=1e-8)


@pytest.mark.parametrize("name", list(MACHINES))
def test_forward_inverse_round_trips(name, rng):
    m = MACHINES[name]
    X, Xd, Xdd = workspace_states(rng, 500)
    tau = inverse_dynamics(X, Xd, Xdd, m)
    np.testing.assert_allclose(forward_dynamics(X, Xd, tau, m), Xdd, rtol=1e-9, atol=1e-10)
    tau2 = rng.uniform(-700.0, 700.0, (500, 2))
    acc = forward_dynamics(X, Xd, tau2, m)
    np.testing.assert_allclose(inverse_dynamics(X, Xd, acc, m), tau2, rtol=1e-10, atol=1e-8)


def test_static_balance_under_gravity(rng):
    # at rest, the forces that hold the machine still give zero acceleration
    X, _, _ = workspace_states(rng, 20)
    zero = np.zeros_like(X)
    tau = inverse_dynamics(X, zero, zero, GRAVITY)
    assert np.all(np.abs(tau) > 1000.0)  # the static load is large (SPEC §2)
    np.testing.assert_allclose(forward_dynamics(X, zero, tau, GRAVITY), 0.0, atol=1e-10)
    # the same forces without gravity lift the machine at exactly -g_y (G = -g_y M e_y)
    np.testing.assert_allclose(
        forward_dynamics(X, zero, tau, DEFAULT), np.broadcast_to([0.0, -G_Y], X.shape), atol=1e-10
    )
    # equation 6 at rest reduces to J^{-T} G, i.e. J^T tau = G
    J = jacobian(X[..., 0], GRAVITY)
    np.testing.assert_allclose(
        np.einsum("nji,nj->ni", J, tau), gravity(X, GRAVITY), rtol=1e-12, atol=1e-9
    )


finite = {"allow_nan": False, "allow_infinity": False}
state = st.tuples(
    st.floats(-0.8, 0.8, **finite),
    st.floats(-1.72, -0.72, **finite),
    st.floats(-0.5, 0.5, **finite),
    st.floats(-0.5, 0.5, **finite),
    st.floats(-3.0, 3.0, **finite),
    st.floats(-3.0, 3.0, **finite),
)


@settings(max_examples=150, deadline=None)
@given(s=state, name=st.sampled_from(sorted(MACHINES)))
def test_property_forward_of_inverse_is_identity(s, name):
    m = MACHINES[name]
    X, Xd, Xdd = np.array(s[:2]), np.array(s[2:4]), np.array(s[4:])
    tau = inverse_dynamics(X, Xd, Xdd, m)
    np.testing.assert_allclose(forward_dynamics(X, Xd, tau, m), Xdd, rtol=1e-9, atol=1e-10)


@settings(max_examples=150, deadline=None)
@given(
    s=state,
    tau=st.tuples(st.floats(-2000.0, 2000.0, **finite), st.floats(-2000.0, 2000.0, **finite)),
    name=st.sampled_from(sorted(MACHINES)),
)
def test_property_inverse_of_forward_is_identity(s, tau, name):
    m = MACHINES[name]
    X, Xd, tau_ = np.array(s[:2]), np.array(s[2:4]), np.array(tau)
    acc = forward_dynamics(X, Xd, tau_, m)
    np.testing.assert_allclose(inverse_dynamics(X, Xd, acc, m), tau_, rtol=1e-10, atol=1e-8)


# --- decoupling (Theorem 1) ---------------------------------------------------------------------


def test_decoupling_force_gives_the_decoupled_acceleration(rng):
    m = DECOUPLED
    X, Xd, v = workspace_states(rng, 300)
    tau = decoupling_force(X, Xd, v, m)
    expected = v - np.asarray(m.C_dec) * contact_force_ref(Xd, m)
    assert np.abs(expected - v).max() > 1e-3  # the contact term really acts
    np.testing.assert_allclose(forward_dynamics(X, Xd, tau, m), expected, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(decoupled_acceleration(Xd, v, m), expected, rtol=1e-13)


@pytest.mark.parametrize("name", ["default", "contact"])
def test_decoupling_without_c_dec_is_inverse_dynamics(name, rng):
    m = MACHINES[name]
    X, Xd, v = workspace_states(rng, 50)
    np.testing.assert_array_equal(decoupling_force(X, Xd, v, m), inverse_dynamics(X, Xd, v, m))
    np.testing.assert_allclose(
        forward_dynamics(X, Xd, decoupling_force(X, Xd, v, m), m), v, rtol=1e-9, atol=1e-10
    )


# --- friction and contact -----------------------------------------------------------------------


def test_friction_hand_values(machine):
    m = machine
    # at q̇ = eps_f the smoothed sign is (2/π)(π/4) = 1/2
    np.testing.assert_allclose(joint_friction(np.array(m.eps_f), m), m.F_v * m.eps_f + m.F_c / 2)
    assert joint_friction(np.array(0.0), m) == 0.0
    # far from zero the dry part saturates at F_c
    np.testing.assert_allclose(joint_friction(np.array(1.0), m), m.F_v + m.F_c, rtol=1e-3)


def test_friction_is_odd_and_monotone(machine):
    v = np.linspace(-1.0, 1.0, 20001)
    f = joint_friction(v, machine)
    np.testing.assert_allclose(f, -joint_friction(-v, machine), rtol=0, atol=1e-12)
    assert np.all(np.diff(f) > 0)
    fc = task_contact_force(np.stack([v, v], axis=-1), CONTACT)
    np.testing.assert_allclose(fc, -task_contact_force(-np.stack([v, v], axis=-1), CONTACT))
    assert np.all(np.diff(fc, axis=0) > 0)


def test_contact_force_is_zero_by_default_and_matches_formula(machine, rng):
    Xd = rng.normal(size=(30, 2))
    np.testing.assert_array_equal(task_contact_force(Xd, machine), 0.0)
    np.testing.assert_allclose(task_contact_force(Xd, CONTACT), contact_force_ref(Xd, CONTACT))


# --- torch and shapes ---------------------------------------------------------------------------


def test_torch_gives_the_same_numbers_as_numpy(rng):
    m = DECOUPLED
    X, Xd, Xdd = workspace_states(rng, 40)
    tau = rng.uniform(-600, 600, (40, 2))
    tX, tXd, tXdd, ttau = (torch.from_numpy(a) for a in (X, Xd, Xdd, tau))
    pairs = [
        (mass_matrix(X[:, 0], m), mass_matrix(tX[:, 0], m)),
        (mass_matrix_dx(X[:, 0], m), mass_matrix_dx(tX[:, 0], m)),
        (kinetic_energy(X, Xd, m), kinetic_energy(tX, tXd, m)),
        (coriolis(X, Xd, m), coriolis(tX, tXd, m)),
        (gravity(X, m), gravity(tX, m)),
        (joint_friction(Xd, m), joint_friction(tXd, m)),
        (task_contact_force(Xd, m), task_contact_force(tXd, m)),
        (inverse_dynamics(X, Xd, Xdd, m), inverse_dynamics(tX, tXd, tXdd, m)),
        (forward_dynamics(X, Xd, tau, m), forward_dynamics(tX, tXd, ttau, m)),
        (decoupling_force(X, Xd, Xdd, m), decoupling_force(tX, tXd, tXdd, m)),
    ]
    for ref, got in pairs:
        assert isinstance(got, torch.Tensor)
        assert got.dtype == torch.float64
        np.testing.assert_allclose(got.numpy(), ref, rtol=1e-13, atol=1e-10)


def test_torch_autograd_through_inverse_dynamics(rng):
    # d tau / d Xdd = J^{-T} M, by autograd
    m = DEFAULT
    X, Xd, Xdd = (torch.from_numpy(a[0]) for a in workspace_states(rng, 1))
    jac = torch.autograd.functional.jacobian(lambda a: inverse_dynamics(X, Xd, a, m), Xdd)
    J, M = jacobian(X[0], m).numpy(), mass_matrix(X[0], m).numpy()
    np.testing.assert_allclose(jac.numpy(), np.linalg.solve(J.T, M), rtol=1e-12)


def test_shapes_with_leading_axes(rng):
    m = DECOUPLED
    X, Xd, Xdd = (a.reshape(3, 4, 2) for a in workspace_states(rng, 12))
    tau = inverse_dynamics(X, Xd, Xdd, m)
    assert tau.shape == (3, 4, 2)
    assert mass_matrix(X[..., 0], m).shape == (3, 4, 2, 2)
    assert kinetic_energy(X, Xd, m).shape == (3, 4)
    assert coriolis(X, Xd, m).shape == (3, 4, 2)
    assert gravity(X, m).shape == (3, 4, 2)
    assert forward_dynamics(X, Xd, tau, m).shape == (3, 4, 2)
    flat = inverse_dynamics(X.reshape(-1, 2), Xd.reshape(-1, 2), Xdd.reshape(-1, 2), m)
    np.testing.assert_allclose(tau, flat.reshape(3, 4, 2), rtol=1e-15)
    # one state, no batch axis
    np.testing.assert_allclose(inverse_dynamics(X[1, 2], Xd[1, 2], Xdd[1, 2], m), tau[1, 2])
    # broadcasting: 3 positions x 4 velocities
    Xb, Xdb = X[:, :1], Xd[:1]
    tau_b = inverse_dynamics(Xb, Xdb, Xdd[:1], m)
    assert tau_b.shape == (3, 4, 2)
    np.testing.assert_allclose(tau_b[2, 3], inverse_dynamics(X[2, 0], Xd[0, 3], Xdd[0, 3], m))


def test_constants_are_finite():
    assert math.isfinite(float(np.sum(mass_matrix(np.linspace(-0.8, 0.8, 11), DEFAULT))))
