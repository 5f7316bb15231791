"""The planar five-bar (SPEC §12): kinematics, singularities, dynamics, design, CasADi model.

The references are computed here, independently of ``pkmpipe.machine.five_bar``: the IK by
trigonometry (``atan2`` and ``acos``, where the module is algebraic), the loop-closure
equations, finite differences, ``numpy.linalg`` (SVD, ``cond``), the kinetic energy of the
bodies from their own velocities by the rod formula, the potential from the heights of the
bodies' centres, and the Euler–Lagrange equations by torch autograd of that Lagrangian.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from scipy.integrate import simpson

from pkmpipe.config import LimitsConfig, kind_config
from pkmpipe.dataset.pairs import draw_pairs
from pkmpipe.exceptions import ConfigError, KinematicsError
from pkmpipe.machine.base import Machine
from pkmpipe.machine.five_bar import FIVE_BAR_DEFAULTS, WORKING_MODE, FiveBar
from pkmpipe.machine.workspace import (
    admissible,
    box_grid,
    check_workspace,
    conditioning_shares,
    straight_paths,
)

DEFAULT = FiveBar()
GRAVITY = dataclasses.replace(DEFAULT, g_y=-9.81)
CONTACT = dataclasses.replace(DEFAULT, C_v=(30.0, 40.0), C_d=(5.0, 8.0))
ALL = dataclasses.replace(CONTACT, g_y=-9.81, C_dec=(0.01, 0.02))
UNEQUAL = dataclasses.replace(DEFAULT, d=0.5, l1=0.7, l2=0.9, m1=4.0, m2=3.0, I_m=0.0)
MACHINES = {
    "default": DEFAULT,
    "gravity": GRAVITY,
    "contact": CONTACT,
    "all": ALL,
    "unequal": UNEQUAL,
}
WS = kind_config("five_bar").workspace
LOWER, UPPER = (WS.x_min, WS.y_min), (WS.x_max, WS.y_max)
KAPPA_MAX = float(FIVE_BAR_DEFAULTS["limits"]["kappa_max"])  # type: ignore[arg-type]


# --- independent references ---------------------------------------------------------------------


def ik_trig(X: np.ndarray, m: FiveBar) -> np.ndarray:
    """Proximal angles by trigonometry (rad), ``(..., 2)``, not wrapped."""
    q = []
    for (ax, ay), sigma in zip(m.base_points, WORKING_MODE, strict=True):
        rx, ry = X[..., 0] - ax, X[..., 1] - ay
        rho = np.hypot(rx, ry)
        q.append(
            np.arctan2(ry, rx) + sigma * np.arccos((m.l1**2 + rho**2 - m.l2**2) / (2 * m.l1 * rho))
        )
    return np.stack(q, axis=-1)


def elbows_trig(X: np.ndarray, m: FiveBar) -> np.ndarray:
    q = ik_trig(X, m)
    return m.base_points + m.l1 * np.stack([np.cos(q), np.sin(q)], axis=-1)


def states(rng: np.random.Generator, n: int, m: FiveBar = DEFAULT, kappa_max: float = KAPPA_MAX):
    """``n`` random states ``(X, Ẋ, Ẍ)``, ``X`` admissible in the design's box."""
    X = np.empty((0, 2))
    while len(X) < n:
        P = np.stack(
            [rng.uniform(WS.x_min, WS.x_max, 4 * n), rng.uniform(WS.y_min, WS.y_max, 4 * n)], -1
        )
        X = np.concatenate([X, P[admissible(m, P, kappa_max)]])
    return X[:n], rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-1.0, 1.0, (n, 2))


def unequal_states(rng: np.random.Generator, n: int):
    """States of the unequal-link machine, in front of its base, well conditioned."""
    X = np.empty((0, 2))
    while len(X) < n:
        P = np.stack([rng.uniform(-0.6, 0.6, 4 * n), rng.uniform(0.7, 1.3, 4 * n)], -1)
        X = np.concatenate([X, P[admissible(UNEQUAL, P, 20.0)]])
    return X[:n], rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-1.0, 1.0, (n, 2))


def machine_states(name: str, rng: np.random.Generator, n: int):
    return unequal_states(rng, n) if name == "unequal" else states(rng, n)


def joint_velocity_fd(X: np.ndarray, Xd: np.ndarray, m: FiveBar, h: float = 1e-6) -> np.ndarray:
    """``q̇`` by central differences of the trigonometric IK along ``Ẋ``."""
    return (ik_trig(X + h * Xd, m) - ik_trig(X - h * Xd, m)) / (2 * h)


def kinetic_energy_of_bodies(X: np.ndarray, Xd: np.ndarray, m: FiveBar) -> np.ndarray:
    """Rotor and proximal rod rotating about ``A_i``; distal rod ``C_i → X`` by the rod formula
    ``(m/6)(|v_C|² + v_C·v_X + |v_X|²)``; EE point mass. Joint rates by finite differences."""
    q = ik_trig(X, m)
    qd = joint_velocity_fd(X, Xd, m)
    T = 0.5 * m.m_ee * (Xd * Xd).sum(-1)
    for i in range(2):
        vC = m.l1 * qd[..., i, None] * np.stack([-np.sin(q[..., i]), np.cos(q[..., i])], -1)
        T = T + 0.5 * (m.m1 * m.l1**2 / 3 + m.I_m) * qd[..., i] ** 2
        T = T + m.m2 / 6 * ((vC * vC).sum(-1) + (vC * Xd).sum(-1) + (Xd * Xd).sum(-1))
    return T


def potential_of_bodies(X: np.ndarray, m: FiveBar) -> np.ndarray:
    """``V = -g_y Σ m_k y_k`` over the bodies' centres (J)."""
    C = elbows_trig(X, m)
    y = X[..., 1]
    heights = m.m_ee * y + (m.m1 * 0.5 * C[..., 1] + m.m2 * 0.5 * (C[..., 1] + y[..., None])).sum(
        -1
    )
    return -m.g_y * heights


def torch_lagrangian(m: FiveBar):
    """``L(X, Ẋ) = T - V`` in torch, from the trigonometric IK (joint rates by autograd)."""
    base = torch.tensor(m.base_points)

    def ik(X):
        r = X[None, :] - base
        rho = torch.linalg.norm(r, dim=-1)
        sig = torch.tensor(WORKING_MODE, dtype=X.dtype)
        return torch.atan2(r[:, 1], r[:, 0]) + sig * torch.acos(
            (m.l1**2 + rho**2 - m.l2**2) / (2 * m.l1 * rho)
        )

    def lagrangian(X, Xd):
        q, qd = ik(X), torch.func.jacrev(ik)(X) @ Xd
        T = 0.5 * m.m_ee * (Xd * Xd).sum()
        V = -m.g_y * m.m_ee * X[1]
        for i in range(2):
            vC = m.l1 * qd[i] * torch.stack([-torch.sin(q[i]), torch.cos(q[i])])
            T = T + 0.5 * (m.m1 * m.l1**2 / 3 + m.I_m) * qd[i] ** 2
            T = T + m.m2 / 6 * ((vC * vC).sum() + (vC * Xd).sum() + (Xd * Xd).sum())
            yC = m.l1 * torch.sin(q[i])
            V = V - m.g_y * (m.m1 * 0.5 * yC + m.m2 * 0.5 * (yC + X[1]))
        return T - V

    return lagrangian


# --- kinematics ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["default", "unequal"])
def test_inverse_kinematics_closes_the_loops_in_the_working_mode(name, rng):
    m = MACHINES[name]
    X, _, _ = machine_states(name, rng, 200)
    q = m.inverse_kinematics(X)
    C = m.base_points + m.l1 * np.stack([np.cos(q), np.sin(q)], axis=-1)
    assert np.allclose(np.linalg.norm(X[:, None, :] - C, axis=-1), m.l2, atol=1e-12)
    # elbow 1 counter-clockwise of A_1 -> X, elbow 2 clockwise of A_2 -> X
    r = X[:, None, :] - m.base_points
    side = r[..., 0] * (C - m.base_points)[..., 1] - r[..., 1] * (C - m.base_points)[..., 0]
    assert np.all(side * np.asarray(WORKING_MODE) > 0)
    assert np.allclose(np.mod(q - ik_trig(X, m) + np.pi, 2 * np.pi) - np.pi, 0.0, atol=1e-12)
    assert np.all((q[:, 0] >= 0) & (q[:, 0] < 2 * np.pi) & (q[:, 1] > -np.pi) & (q[:, 1] <= np.pi))


@pytest.mark.parametrize("name", ["default", "unequal"])
def test_forward_kinematics_round_trip(name, rng):
    m = MACHINES[name]
    X, _, _ = machine_states(name, rng, 300)
    assert np.allclose(m.forward_kinematics(m.inverse_kinematics(X)), X, atol=1e-12)
    q = m.inverse_kinematics(X)
    assert np.allclose(m.inverse_kinematics(m.forward_kinematics(q)), q, atol=1e-10)
    assert m.forward_kinematics(q.reshape(3, 100, 2)).shape == (3, 100, 2)


def test_forward_kinematics_keeps_the_assembly_mode(rng):
    """FK lands in ``det A > 0``; in the pocket of the other mode it returns another pose."""
    X, _, _ = states(rng, 100)
    C = elbows_trig(X, DEFAULT)
    u = X[:, None, :] - C
    assert np.all(u[:, 0, 0] * u[:, 1, 1] - u[:, 0, 1] * u[:, 1, 0] > 0)
    pocket = np.array([0.0, 0.2])
    assert DEFAULT.type2_margin(pocket) < 0
    other = DEFAULT.forward_kinematics(DEFAULT.inverse_kinematics(pocket))
    assert np.linalg.norm(other - pocket) > 0.1
    assert DEFAULT.type2_margin(other) > 0


@pytest.mark.parametrize("name", ["default", "unequal"])
def test_jacobian_matches_finite_differences_of_the_ik(name, rng):
    m = MACHINES[name]
    X, _, _ = machine_states(name, rng, 100)
    h = 1e-6
    J = m.jacobian(X)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        fd = (m.inverse_kinematics(X + e) - m.inverse_kinematics(X - e)) / (2 * h)
        fd = np.mod(fd * 2 * h + np.pi, 2 * np.pi) / (2 * h) - np.pi / (2 * h)  # across a cut
        assert np.allclose(J[..., k], fd, rtol=1e-7, atol=1e-7)


def test_jacobian_derivative_matches_finite_differences_along_a_motion(rng):
    X, Xd, Xdd = states(rng, 100)
    h = 1e-5

    def along(t):
        return DEFAULT.jacobian(X + t * Xd + 0.5 * t * t * Xdd)

    fd = (along(h) - along(-h)) / (2 * h)
    assert np.allclose(DEFAULT.jacobian_derivative(X, Xd), fd, rtol=1e-7, atol=1e-7)
    # q̈ = J Ẍ + J̇ Ẋ against the second difference of the trigonometric IK
    qdd = (
        ik_trig(X + h * Xd + 0.5 * h * h * Xdd, DEFAULT)
        - 2 * ik_trig(X, DEFAULT)
        + ik_trig(X - h * Xd + 0.5 * h * h * Xdd, DEFAULT)
    ) / h**2
    model = (
        DEFAULT.jacobian(X) @ Xdd[..., None] + DEFAULT.jacobian_derivative(X, Xd) @ Xd[..., None]
    )[..., 0]
    assert np.allclose(model, qdd, rtol=1e-4, atol=1e-4)


def test_condition_number_matches_numpy_svd(rng):
    X, _, _ = states(rng, 300)
    J = DEFAULT.jacobian(X)
    sv = np.linalg.svd(J, compute_uv=False)
    assert np.allclose(DEFAULT.condition_number(X), sv[:, 0] / sv[:, 1], rtol=1e-12)
    assert np.allclose(DEFAULT.condition_number(X), np.linalg.cond(J, 2), rtol=1e-12)
    # the signed inverse: 1/kappa with the sign of det A of the elbows found by trigonometry
    P = box_grid(LOWER, UPPER, 41).reshape(-1, 2)
    P = P[DEFAULT.reach_margin(P) > 1e-3]
    u = P[:, None, :] - elbows_trig(P, DEFAULT)
    detA = u[:, 0, 0] * u[:, 1, 1] - u[:, 0, 1] * u[:, 1, 0]
    s = DEFAULT.inverse_condition_number(P)
    sv = np.linalg.svd(DEFAULT.jacobian(P), compute_uv=False)
    assert np.allclose(np.abs(s), sv[:, 1] / sv[:, 0], rtol=1e-10)
    assert np.all(np.sign(s) == np.sign(detA))
    assert (detA < 0).any()


def test_torch_matches_numpy_and_gradients_pass(rng):
    X, Xd, Xdd = states(rng, 12)
    Xs, Xds, Xdds = (a.reshape(3, 4, 2) for a in (X, Xd, Xdd))
    T = [torch.tensor(a, requires_grad=True) for a in (Xs, Xds, Xdds)]
    for f, args in [
        (DEFAULT.inverse_kinematics, (0,)),
        (DEFAULT.jacobian, (0,)),
        (DEFAULT.jacobian_derivative, (0, 1)),
        (DEFAULT.condition_number, (0,)),
        (DEFAULT.inverse_condition_number, (0,)),
        (DEFAULT.reach_margin, (0,)),
        (DEFAULT.mass_matrix, (0,)),
        (DEFAULT.coriolis, (0, 1)),
        (GRAVITY.gravity, (0,)),
        (ALL.inverse_dynamics, (0, 1, 2)),
        (ALL.forward_dynamics, (0, 1, 2)),
        (ALL.decoupling_force, (0, 1, 2)),
    ]:
        a = [(Xs, Xds, Xdds)[i] for i in args]
        t = [T[i] for i in args]
        out_np, out_t = f(*a), f(*t)
        assert out_t.shape == np.shape(out_np)
        assert out_np.shape[:2] == (3, 4)
        assert np.allclose(out_t.detach().numpy(), out_np, rtol=1e-12, atol=1e-12)
    # autograd of kappa against central differences
    x0 = torch.tensor(X[0], requires_grad=True)
    DEFAULT.condition_number(x0).backward()
    h = 1e-6
    fd = [
        (DEFAULT.condition_number(X[0] + h * e) - DEFAULT.condition_number(X[0] - h * e)) / (2 * h)
        for e in np.eye(2)
    ]
    assert np.allclose(x0.grad.numpy(), fd, rtol=1e-6, atol=1e-8)


# --- singularities ------------------------------------------------------------------------------


def test_type2_singularity_where_the_distal_links_align_and_kappa_blows_up():
    m = DEFAULT
    # on the symmetry axis, the EE meets the segment between the elbows at y* (by hand):
    # elbows at (-l2, y*) and (l2, y*), |C_1 - A_1|² = (l2 - d/2)² + y*² = l1²
    y_star = math.sqrt(m.l1**2 - (m.l2 - m.d / 2) ** 2)
    X = m.locate_singularity([0.0, 0.2], [0.0, 0.8], kind="type2")
    assert X == pytest.approx([0.0, y_star], abs=1e-10)
    # anywhere on the locus: the trigonometric elbows put the distal links on one line
    for end in ([0.7, 0.7], [-0.6, 0.3], [0.45, -0.05]):
        Xs = m.locate_singularity([0.0, 0.2], end, kind="type2")
        u = Xs[None, :] - elbows_trig(Xs[None, :], m)[0]
        assert abs(u[0, 0] * u[1, 1] - u[0, 1] * u[1, 0]) / m.l2**2 < 1e-9
        n = (np.asarray(end) - [0.0, 0.2]) / np.linalg.norm(np.asarray(end) - [0.0, 0.2])
        k = [float(m.condition_number(Xs + delta * n)) for delta in (1e-3, 1e-4, 1e-5)]
        assert k[2] > 1e4
        assert k[1] / k[0] == pytest.approx(10, rel=0.1)
        assert (
            np.linalg.det(m.jacobian(Xs + 1e-6 * n)) * np.linalg.det(m.jacobian(Xs - 1e-6 * n)) < 0
        )


def test_type1_singularity_on_the_reach_boundary():
    m = UNEQUAL
    X = m.locate_singularity([0.3, 1.0], [0.3, 2.0], kind="type1")
    rho = np.linalg.norm(X - m.base_points, axis=-1)
    assert rho[0] == pytest.approx(m.l1 + m.l2, abs=1e-10)  # leg 1 stretched
    n = np.array([0.0, -1.0])
    assert float(m.type1_margin(X + 1e-8 * n)) < 1e-3
    assert float(m.condition_number(X + 1e-8 * n)) > 1e3
    X = m.locate_singularity([0.25, 0.6], [0.25, 0.0], kind="type1")  # folded: |X - A_2| = l2 - l1
    assert np.linalg.norm(X - m.base_points[1]) == pytest.approx(m.l2 - m.l1, abs=1e-10)
    with pytest.raises(ValueError, match="does not change sign"):
        m.locate_singularity([0.0, 1.0], [0.1, 1.1], kind="type1")


# --- dynamics -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["default", "unequal"])
def test_mass_matrix_matches_the_kinetic_energy_of_the_bodies(name, rng):
    m = MACHINES[name]
    X, Xd, _ = machine_states(name, rng, 200)
    M = m.mass_matrix(X)
    assert np.allclose(M, M.mT, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(M) > 0)
    T = 0.5 * np.einsum("ni,nij,nj->n", Xd, M, Xd)
    assert np.allclose(T, kinetic_energy_of_bodies(X, Xd, m), rtol=1e-8)
    assert np.allclose(m.kinetic_energy(X, Xd), T, rtol=1e-12)


@pytest.mark.parametrize("name", ["default", "gravity", "unequal"])
def test_coriolis_and_gravity_match_autograd_of_the_lagrangian(name, rng):
    m = MACHINES[name]
    X, Xd, _ = machine_states(name, rng, 30)
    L = torch_lagrangian(m)
    for x, xd in zip(X, Xd, strict=True):
        xt, xdt = torch.tensor(x), torch.tensor(xd)
        # d/dt(∂L/∂Ẋ) at Ẍ = 0 is (∂²L/∂Ẋ∂X) Ẋ
        ddt = torch.func.jacrev(torch.func.grad(L, argnums=1), argnums=0)(xt, xdt) @ xdt
        dLdX = torch.func.grad(L, argnums=0)(xt, xdt)
        c_plus_G = (ddt - dLdX).numpy()  # Lagrange: the task force needed at Ẍ = 0
        H = torch.func.jacrev(torch.func.grad(L, argnums=1), argnums=1)(xt, xdt).numpy()
        assert np.allclose(m.mass_matrix(x), H, rtol=1e-8)
        assert np.allclose(m.coriolis(x, xd) + m.gravity(x), c_plus_G, rtol=1e-7, atol=1e-9)
        V = lambda z: float(potential_of_bodies(z[None], m)[0])  # noqa: E731
        h = 1e-6
        gfd = [(V(x + h * e) - V(x - h * e)) / (2 * h) for e in np.eye(2)]
        assert np.allclose(m.gravity(x), gfd, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("name", list(MACHINES))
def test_closed_form_inverse_dynamics_equals_the_generic_composition(name, rng):
    m = MACHINES[name]
    X, Xd, Xdd = machine_states(name, rng, 200)
    assert np.allclose(
        m.inverse_dynamics(X, Xd, Xdd),
        Machine.inverse_dynamics(m, X, Xd, Xdd),
        rtol=1e-10,
        atol=1e-10,
    )


@pytest.mark.parametrize("name", list(MACHINES))
def test_inverse_and_forward_dynamics_are_inverse(name, rng):
    m = MACHINES[name]
    X, Xd, Xdd = machine_states(name, rng, 200)
    tau = m.inverse_dynamics(X, Xd, Xdd)
    assert np.allclose(m.forward_dynamics(X, Xd, tau), Xdd, rtol=1e-9, atol=1e-9)
    v = m.decoupled_acceleration(Xd, Xdd)
    assert np.allclose(m.decoupling_force(X, Xd, Xdd), m.inverse_dynamics(X, Xd, v), rtol=1e-12)


@pytest.mark.parametrize("name", ["default", "all", "unequal"])
def test_power_balance_along_a_smooth_motion(name):
    """``∫ (τ - τ_f)ᵀ q̇ - f_cᵀ Ẋ dt = ΔT + ΔV`` with T and V of the bodies (not of M, G)."""
    m = MACHINES[name]
    t = np.linspace(0.0, 2.0, 4001)
    w = np.pi
    c, r = (np.array([0.0, 1.0]), 0.15) if name == "unequal" else (np.array([0.5, 0.4]), 0.2)
    X = c + r * np.stack([np.cos(w * t) + 0.3 * np.sin(2 * w * t), np.sin(w * t)], -1)
    Xd = r * np.stack([-w * np.sin(w * t) + 0.6 * w * np.cos(2 * w * t), w * np.cos(w * t)], -1)
    Xdd = r * np.stack(
        [-w * w * np.cos(w * t) - 1.2 * w * w * np.sin(2 * w * t), -w * w * np.sin(w * t)], -1
    )
    assert admissible(m, X, 20.0).all()
    tau = m.inverse_dynamics(X, Xd, Xdd)
    qd = (m.jacobian(X) @ Xd[..., None])[..., 0]
    power = ((tau - m.joint_friction(qd)) * qd).sum(-1) - (m.task_contact_force(Xd) * Xd).sum(-1)
    work = simpson(power, x=t)
    E = kinetic_energy_of_bodies(X, Xd, m) + potential_of_bodies(X, m)
    assert abs(power).max() > 1.0  # a motion that exchanges energy
    assert work == pytest.approx(E[-1] - E[0], abs=1e-6 * simpson(abs(power), x=t))


# --- CasADi model -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(MACHINES))
def test_casadi_model_matches_numpy(name, rng):
    pytest.importorskip("casadi")
    from pkmpipe.reference import five_bar as ref

    m = MACHINES[name]
    X, Xd, v = machine_states(name, rng, 25)
    for x, xd, a in zip(X, Xd, v, strict=True):
        tau = [float(t) for t in ref.actuator_forces(m, list(x), list(xd), list(a))]
        assert np.allclose(tau, m.decoupling_force(x, xd, a), rtol=1e-9, atol=1e-9)
        assert float(ref.condition_number(m, x)) == pytest.approx(
            float(m.condition_number(x)), rel=1e-10
        )
        assert float(ref.inverse_condition_number(m, x)) == pytest.approx(
            float(m.inverse_condition_number(x)), rel=1e-10
        )
    pocket = np.array([0.0, 0.2])
    assert float(ref.inverse_condition_number(DEFAULT, pocket)) < 0


# --- bad input ----------------------------------------------------------------------------------


def test_pose_out_of_reach_raises_one_line_naming_it():
    with pytest.raises(KinematicsError, match=r"pose X = \(1\.5000, 1\.2000\) m is out of") as e:
        DEFAULT.inverse_kinematics(np.array([[0.0, 0.5], [1.5, 1.2]]))
    assert "\n" not in str(e.value)
    with pytest.raises(KinematicsError, match="out of the five-bar's reach"):
        UNEQUAL.inverse_kinematics([0.25, 0.05])  # inside the hole around A_2 (l2 - l1 = 0.2)
    with pytest.raises(KinematicsError, match=r"pose X = \(-0\.1000, 0\.0000\) m is a base joint"):
        DEFAULT.inverse_kinematics(DEFAULT.base_points)
    with pytest.raises(KinematicsError, match=r"elbows are .* apart"):
        DEFAULT.forward_kinematics([np.pi, 0.0])  # elbows 1.8 m apart > 2 l2
    with pytest.raises(KinematicsError, match="working mode"):
        DEFAULT.forward_kinematics([-np.pi / 2, -np.pi / 2])  # both elbows behind the base


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"d": 0.0}, r"machine\.d = 0\.0 is not allowed"),
        ({"m1": -1.0}, r"machine\.m1 = -1\.0"),
        ({"d": 3.3}, r"machine\.d = 3\.3 must be below"),
        ({"eps_f": 0.0}, r"machine\.eps_f"),
        ({"m_ee": 0.0, "m2": 0.0}, r"machine\.m_ee = 0\.0"),
        ({"C_v": (1.0, math.nan)}, r"C_v\[1\]"),
    ],
)
def test_bad_parameters_are_refused(changes, match):
    with pytest.raises(ConfigError, match=match):
        dataclasses.replace(DEFAULT, **changes)


def test_check_workspace_refuses_unreachable_and_split_boxes():
    check_workspace(DEFAULT, LOWER, UPPER, KAPPA_MAX)
    with pytest.raises(
        ConfigError,
        match=r"workspace\.x_max = 1\.3 and workspace\.y_max = 0\.9: the box is not reachable",
    ):
        check_workspace(DEFAULT, LOWER, (1.3, 0.9), KAPPA_MAX)
    with pytest.raises(ConfigError, match=r"workspace\.y_max = 1\.6: the box is not reachable"):
        check_workspace(DEFAULT, (-0.4, 0.0), (0.4, 1.6))
    with pytest.raises(ConfigError, match="out of reach"):
        check_workspace(UNEQUAL, (-0.5, -0.3), (0.5, 0.9))  # holds the holes round the base
    with pytest.raises(ConfigError, match="2 disconnected regions"):
        check_workspace(DEFAULT, (-0.3, -0.25), (0.3, 0.8), KAPPA_MAX)  # the zone cuts it in two
    with pytest.raises(ConfigError, match=r"limits\.kappa_max = 1\.001 leaves no pose"):
        check_workspace(DEFAULT, LOWER, UPPER, 1.001)


# --- the design ---------------------------------------------------------------------------------


def test_design_defaults_are_valid_configuration_sections():
    machine = dict(FIVE_BAR_DEFAULTS["machine"])
    assert machine.pop("kind") == "five_bar"
    assert FiveBar(**machine) == DEFAULT  # type: ignore[arg-type]
    assert machine == {f.name: getattr(DEFAULT, f.name) for f in dataclasses.fields(FiveBar)}
    WS.validate()
    LimitsConfig(**FIVE_BAR_DEFAULTS["limits"]).validate()  # type: ignore[arg-type]
    assert FIVE_BAR_DEFAULTS["problem"] == {"N": 20}


def test_design_kappa_zone_is_interior_and_cuts_random_moves():
    """SPEC §12 asks the conditioning limit to cut into the box: measured on the design."""
    ok = admissible(DEFAULT, box_grid(LOWER, UPPER), KAPPA_MAX)
    assert ok[0].all()
    assert ok[-1].all()
    assert ok[:, 0].all()
    assert ok[:, -1].all()
    shares = conditioning_shares(DEFAULT, LOWER, UPPER, KAPPA_MAX, draw_pairs(500, 2024, WS))
    assert 0.05 <= shares.box_share <= 0.20
    assert shares.crossing_share >= 0.10


def test_design_no_period_chord_jumps_the_singular_pocket(rng):
    """Two admissible samples one period apart (``|ΔX| <= v_max h_max``) never straddle the
    type-2 locus or its pocket: the conditioning constraint at the samples suffices."""
    lim = FIVE_BAR_DEFAULTS["limits"]
    reach = float(lim["v_max"]) * float(lim["h_max"]) * math.sqrt(2)  # type: ignore[arg-type]
    a = np.stack([rng.uniform(-0.55, 0.55, 60000), rng.uniform(-0.3, 0.75, 60000)], -1)
    ang = rng.uniform(0.0, 2 * np.pi, len(a))
    b = a + rng.uniform(0.02, reach, len(a))[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1)
    keep = admissible(DEFAULT, a, KAPPA_MAX) & admissible(DEFAULT, b, KAPPA_MAX)
    paths = straight_paths(np.concatenate([a[keep], b[keep]], axis=-1), n=61)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = DEFAULT.inverse_condition_number(paths)
    assert keep.sum() > 10000
    assert np.all(s > 0)


def test_design_torque_limits_cap_the_acceleration_like_the_papers(rng):
    """At rest, the torque limits allow about 0.5 m/s² (paper: 0.5 and 0.84 m/s²)."""
    X, _, _ = states(rng, 2000)
    tau_max = np.asarray(FIVE_BAR_DEFAULTS["limits"]["tau_max"])
    for direction in np.eye(2):
        tau = DEFAULT.inverse_dynamics(X, 0 * X, np.broadcast_to(direction, X.shape))
        a = np.min(tau_max / np.abs(tau), axis=-1)
        assert 0.3 < np.median(a) < 1.0


def test_kappa_map_figure():
    from pkmpipe.evaluation.figures import plot_kappa_map

    line = np.linspace([-0.6, 0.6], [0.6, -0.2], 21)
    fig = plot_kappa_map(DEFAULT, WS, KAPPA_MAX, paths=[("straight", line)], n=61)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x (m)"
    assert ax.get_ylabel() == "y (m)"
    assert "straight" in [t.get_text() for t in fig.legends[0].get_texts()]
    assert not admissible(DEFAULT, line, KAPPA_MAX).all()
