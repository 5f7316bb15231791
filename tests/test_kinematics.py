"""Kinematics (SPEC §1): IK/FK, Jacobian and its x-derivative, condition number.

Cross-checks against independent computations: finite differences of the IK, the loop-closure
equations written out here, and ``numpy.linalg.svd`` / ``cond``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from pkmpipe.config import MachineConfig
from pkmpipe.exceptions import KinematicsError
from pkmpipe.machine import (
    condition_number,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    jacobian_dx,
    joint_velocity,
    slope_terms,
)

X_BOX = (-0.8, 0.8)
Y_BOX = (-1.72, -0.72)


def workspace_points(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` uniform points of the default workspace box, shape ``(n, 2)``."""
    return np.stack([rng.uniform(*X_BOX, n), rng.uniform(*Y_BOX, n)], axis=-1)


def loop_closure_residual(X: np.ndarray, q: np.ndarray, m: MachineConfig) -> np.ndarray:
    """``|A_i - B_i|² - L²`` from the attachment points of SPEC §1, shape ``(..., 2)``."""
    x, y = X[..., 0], X[..., 1]
    A1x, A2x = x + m.r, x - m.r
    B1x, B2x = m.R, -m.R
    r1 = (A1x - B1x) ** 2 + (y - q[..., 0]) ** 2 - m.L**2
    r2 = (A2x - B2x) ** 2 + (y - q[..., 1]) ** 2 - m.L**2
    return np.stack([r1, r2], axis=-1)


# --- inverse / forward kinematics ---------------------------------------------------------------


def test_ik_hand_case_at_centre(machine):
    # x = 0: both legs are offset by R - r horizontally, sliders at y + sqrt(L² - (R - r)²)
    q = inverse_kinematics(np.array([0.0, -1.0]), machine)
    s = np.sqrt(machine.L**2 - (machine.R - machine.r) ** 2)
    np.testing.assert_allclose(q, [-1.0 + s, -1.0 + s], rtol=0, atol=1e-15)


def test_ik_satisfies_loop_closure_on_branch_above(machine, rng):
    X = workspace_points(rng, 500)
    q = inverse_kinematics(X, machine)
    np.testing.assert_allclose(loop_closure_residual(X, q, machine), 0.0, atol=1e-12)
    assert np.all(q > X[..., 1:2]), "sliders must sit above the EE"


def test_fk_of_ik_is_identity(machine, rng):
    X = workspace_points(rng, 500)
    np.testing.assert_allclose(
        forward_kinematics(inverse_kinematics(X, machine), machine), X, rtol=0, atol=1e-12
    )


def test_ik_of_fk_is_identity(machine, rng):
    # random slider heights (not made by the IK): FK must meet the loop closure and invert exactly
    q = rng.uniform(-0.5, 1.0, size=(500, 2))
    q[:, 1] = q[:, 0] + rng.uniform(-0.3, 0.3, 500)
    X = forward_kinematics(q, machine)
    np.testing.assert_allclose(loop_closure_residual(X, q, machine), 0.0, atol=1e-12)
    np.testing.assert_allclose(inverse_kinematics(X, machine), q, rtol=0, atol=1e-12)


def test_ik_unreachable_x_raises(machine):
    # |a_1| = |x + r - R| >= L for x >= L + R - r
    x_bad = machine.L + machine.R - machine.r + 0.01
    with pytest.raises(KinematicsError, match="out of reach"):
        inverse_kinematics(np.array([[0.0, -1.0], [x_bad, -1.0]]), machine)
    with pytest.raises(KinematicsError, match="out of reach"):
        inverse_kinematics(np.array([-x_bad, -1.0]), machine)


def test_fk_sliders_too_far_apart_raises(machine):
    with pytest.raises(KinematicsError, match=r"exceeds 2 L"):
        forward_kinematics(np.array([[0.5, 0.5], [0.0, 2.5 * machine.L]]), machine)


def test_ik_fk_broadcast_over_leading_axes(machine, rng):
    X = workspace_points(rng, 12).reshape(3, 4, 2)
    q = inverse_kinematics(X, machine)
    assert q.shape == (3, 4, 2)
    flat = inverse_kinematics(X.reshape(-1, 2), machine).reshape(3, 4, 2)
    np.testing.assert_array_equal(q, flat)
    np.testing.assert_allclose(forward_kinematics(q, machine), X, atol=1e-12)


# --- Jacobian -----------------------------------------------------------------------------------


def test_jacobian_matches_finite_differences_of_ik(machine, rng):
    X = workspace_points(rng, 200)
    Xd = rng.normal(size=(200, 2))
    h = 1e-6
    qd_fd = (inverse_kinematics(X + h * Xd, machine) - inverse_kinematics(X - h * Xd, machine)) / (
        2 * h
    )
    J = jacobian(X[..., 0], machine)
    np.testing.assert_allclose(J @ Xd[..., None], qd_fd[..., None], rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(joint_velocity(X[..., 0], Xd, machine), qd_fd, rtol=1e-7, atol=1e-8)
    # columns one by one: dq/dx and dq/dy
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        col = (inverse_kinematics(X + e, machine) - inverse_kinematics(X - e, machine)) / (2 * h)
        np.testing.assert_allclose(J[..., :, j], col, rtol=1e-7, atol=1e-8)


def test_jacobian_structure_and_determinant(machine, rng):
    x = rng.uniform(*X_BOX, 100)
    J = jacobian(x, machine)
    p, q = slope_terms(x, machine)
    np.testing.assert_array_equal(J[..., :, 1], 1.0)
    np.testing.assert_allclose(np.linalg.det(J), p - q, rtol=1e-12)


def test_jacobian_dx_matches_finite_differences(machine, rng):
    x = rng.uniform(*X_BOX, 200)
    h = 1e-6
    fd = (jacobian(x + h, machine) - jacobian(x - h, machine)) / (2 * h)
    np.testing.assert_allclose(jacobian_dx(x, machine), fd, rtol=1e-6, atol=1e-8)


def test_jacobian_dx_on_another_geometry():
    m = MachineConfig(r=0.3, R=1.5, L=2.5)
    x = np.linspace(-0.9, 0.9, 50)
    h = 1e-6
    fd = (jacobian(x + h, m) - jacobian(x - h, m)) / (2 * h)
    np.testing.assert_allclose(jacobian_dx(x, m), fd, rtol=1e-6, atol=1e-8)


# --- condition number ---------------------------------------------------------------------------


def _svd_kappa(J: np.ndarray) -> np.ndarray:
    s = np.linalg.svd(J, compute_uv=False)
    return s[..., 0] / s[..., -1]


def test_condition_number_matches_svd_over_workspace(machine):
    x = np.linspace(*X_BOX, 2001)
    kappa = condition_number(x, machine)
    J = jacobian(x, machine)
    np.testing.assert_allclose(kappa, _svd_kappa(J), rtol=1e-12)
    np.testing.assert_allclose(kappa, np.linalg.cond(J, 2), rtol=1e-12)


def test_condition_number_measured_range_on_default_workspace(machine):
    # SPEC §1: "over the paper's workspace kappa stays in [3.95, 4.24]" (J depends on x only)
    kappa = condition_number(np.linspace(*X_BOX, 4001), machine)
    assert 3.95 <= kappa.min() < 3.96
    assert 4.23 < kappa.max() <= 4.24


@pytest.mark.parametrize("gap", [1e-2, 1e-3, 1e-4])
def test_condition_number_near_type2_singularity(gap):
    # R - r -> 0 makes the legs parallel (p = q, det J = 0) everywhere: kappa ~ 1/gap
    m = MachineConfig(r=0.75, R=0.75 + gap, L=1.9725)
    x = np.linspace(-0.8, 0.8, 201)
    kappa = condition_number(x, m)
    J = jacobian(x, m)
    assert kappa.min() > 0.5 / gap
    np.testing.assert_allclose(kappa, _svd_kappa(J), rtol=1e-9)
    np.testing.assert_allclose(kappa, np.linalg.cond(J, 2), rtol=1e-9)


def test_condition_number_grows_towards_type1_singularity():
    # x -> (R - r) - L: leg 1 becomes perpendicular to its rail (a_1 -> -L), kappa -> inf
    m = MachineConfig()
    x_sing = m.R - m.r - m.L
    x = x_sing + np.array([1e-1, 1e-2, 1e-3, 1e-4])
    kappa = condition_number(x, m)
    assert np.all(np.diff(kappa) > 0)
    np.testing.assert_allclose(kappa, _svd_kappa(jacobian(x, m)), rtol=1e-8)


def test_condition_number_on_random_geometries(rng):
    for _ in range(20):
        r = rng.uniform(0.1, 1.0)
        m = MachineConfig(r=r, R=r + rng.uniform(0.05, 1.5), L=rng.uniform(2.5, 4.0))
        x = rng.uniform(-1.0, 1.0, 50)
        np.testing.assert_allclose(condition_number(x, m), _svd_kappa(jacobian(x, m)), rtol=1e-10)


# --- torch and shapes ---------------------------------------------------------------------------


def test_torch_gives_the_same_numbers_as_numpy(machine, rng):
    X = workspace_points(rng, 50)
    Xd = rng.normal(size=(50, 2))
    Xt, Xdt = torch.from_numpy(X), torch.from_numpy(Xd)
    pairs = [
        (inverse_kinematics(X, machine), inverse_kinematics(Xt, machine)),
        (jacobian(X[:, 0], machine), jacobian(Xt[:, 0], machine)),
        (jacobian_dx(X[:, 0], machine), jacobian_dx(Xt[:, 0], machine)),
        (joint_velocity(X[:, 0], Xd, machine), joint_velocity(Xt[:, 0], Xdt, machine)),
        (condition_number(X[:, 0], machine), condition_number(Xt[:, 0], machine)),
    ]
    for ref, got in pairs:
        assert isinstance(got, torch.Tensor)
        assert got.dtype == torch.float64
        np.testing.assert_allclose(got.numpy(), ref, rtol=1e-14, atol=1e-14)
    q = inverse_kinematics(X, machine)
    np.testing.assert_allclose(forward_kinematics(torch.from_numpy(q), machine), X, atol=1e-12)


def test_torch_autograd_of_ik_is_the_jacobian(machine, rng):
    X = torch.from_numpy(workspace_points(rng, 1)[0]).requires_grad_(True)
    J_auto = torch.autograd.functional.jacobian(lambda z: inverse_kinematics(z, machine), X)
    np.testing.assert_allclose(J_auto.numpy(), jacobian(X.detach()[0], machine).numpy(), rtol=1e-13)


def test_shapes_with_leading_axes(machine, rng):
    X = workspace_points(rng, 12).reshape(3, 4, 2)
    Xd = rng.normal(size=(3, 4, 2))
    x = X[..., 0]
    assert inverse_kinematics(X, machine).shape == (3, 4, 2)
    assert jacobian(x, machine).shape == (3, 4, 2, 2)
    assert jacobian_dx(x, machine).shape == (3, 4, 2, 2)
    assert joint_velocity(x, Xd, machine).shape == (3, 4, 2)
    assert condition_number(x, machine).shape == (3, 4)
    # every entry equals the unbatched evaluation
    i, j = 2, 1
    np.testing.assert_allclose(jacobian(x, machine)[i, j], jacobian(x[i, j], machine), rtol=1e-15)
    np.testing.assert_allclose(
        joint_velocity(x, Xd, machine)[i, j], joint_velocity(x[i, j], Xd[i, j], machine)
    )
    # scalar input gives a single 2x2 matrix
    assert jacobian(0.1, machine).shape == (2, 2)


def test_other_geometry_changes_results(machine):
    other = dataclasses.replace(machine, L=2.2)
    x = np.array([0.3])
    assert not np.allclose(jacobian(x, machine), jacobian(x, other))
