"""The final state as an affine map of ``v`` and the exact correction onto the goal (SPEC §5, §10).

Checks against independent computations: the closed-form Jacobian against finite differences
of a step-by-step rollout; the correction against numpy's minimum-norm least squares and a KKT
solve of the weighted problem; the per-axis closed form against the general one; numpy and
torch alike.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pkmpipe.ocp.projection import (
    final_state_jacobian,
    minimum_norm_correction,
    project_to_goal,
)

B, N, n = 5, 12, 2


@pytest.fixture
def move(rng):
    h = rng.uniform(0.01, 0.7, (B, N))
    v = rng.uniform(-0.5, 0.5, (B, N, n))
    X0 = rng.uniform(-0.8, 0.8, (B, n))
    Xd0 = rng.uniform(-0.1, 0.1, (B, n))
    goal = rng.uniform(-0.8, 0.8, (B, n))
    return h, v, X0, Xd0, goal


def _final(h, v, X0, Xd0, goal):
    """Step-by-step exact rollout, written out: ``(X_N - goal, Ẋ_N)``, ``(B, 2n)``."""
    X, Xd = X0.copy(), Xd0.copy()
    for k in range(h.shape[1]):
        hk = h[:, k, None]
        X, Xd = X + hk * Xd + 0.5 * hk * hk * v[:, k], Xd + hk * v[:, k]
    return np.concatenate([X - goal, Xd], 1)


def test_jacobian_matches_finite_differences(move):
    h, v, X0, Xd0, goal = move
    c, A = final_state_jacobian(h, v, X0, Xd0, goal)
    np.testing.assert_allclose(c, _final(h, v, X0, Xd0, goal), atol=1e-13)
    z = np.concatenate([h, v.reshape(B, -1)], 1)
    eps = 1e-6
    for j in range(z.shape[1]):
        zp, zm = z.copy(), z.copy()
        zp[:, j] += eps
        zm[:, j] -= eps
        fp = _final(zp[:, :N], zp[:, N:].reshape(B, N, n), X0, Xd0, goal)
        fm = _final(zm[:, :N], zm[:, N:].reshape(B, N, n), X0, Xd0, goal)
        np.testing.assert_allclose(A[:, :, j], (fp - fm) / (2 * eps), atol=1e-8)


def test_projection_reaches_the_goal_at_rest(move):
    h, v, X0, Xd0, goal = move
    vp = project_to_goal(h, v, X0, Xd0, goal)
    assert np.abs(_final(h, vp, X0, Xd0, goal)).max() <= 1e-12


def test_projection_is_the_minimum_norm_correction(move):
    h, v, X0, Xd0, goal = move
    dv = project_to_goal(h, v, X0, Xd0, goal) - v
    c, A = final_state_jacobian(h, v, X0, Xd0, goal)
    for b in range(B):
        ref = np.linalg.lstsq(A[b, :, N:], -c[b], rcond=None)[0]  # minimum-norm solution
        np.testing.assert_allclose(dv[b].ravel(), ref, atol=1e-12)
    general = minimum_norm_correction(c, A[:, :, N:]).reshape(B, N, n)
    np.testing.assert_allclose(dv, general, atol=1e-12)


def test_weighted_projection_solves_its_kkt_system(move, rng):
    h, v, X0, Xd0, goal = move
    w = rng.uniform(0.2, 5.0, (B, N, n))
    dv = project_to_goal(h, v, X0, Xd0, goal, 1.0 / w) - v
    c, A = final_state_jacobian(h, v, X0, Xd0, goal)
    m = N * n
    for b in range(B):
        Av = A[b, :, N:]
        K = np.block([[np.diag(w[b].ravel()), Av.T], [Av, np.zeros((2 * n, 2 * n))]])
        sol = np.linalg.solve(K, np.concatenate([np.zeros(m), -c[b]]))
        np.testing.assert_allclose(dv[b].ravel(), sol[:m], atol=1e-11)
    general = minimum_norm_correction(c, A[:, :, N:], (1.0 / w).reshape(B, -1)).reshape(B, N, n)
    np.testing.assert_allclose(dv, general, atol=1e-11)


def test_frozen_components_do_not_move(move):
    h, v, X0, Xd0, goal = move
    c, A = final_state_jacobian(h, v, X0, Xd0, goal)
    free = np.ones((B, N * n))
    free[:, :6] = 0.0
    dv = minimum_norm_correction(c, A[:, :, N:], free)
    assert np.all(dv[:, :6] == 0.0)
    vp = v + dv.reshape(B, N, n)
    assert np.abs(_final(h, vp, X0, Xd0, goal)).max() <= 1e-11


def test_numpy_and_torch_agree(move):
    h, v, X0, Xd0, goal = move
    t = [torch.as_tensor(a, dtype=torch.float64) for a in move]
    np.testing.assert_allclose(
        project_to_goal(*t).numpy(), project_to_goal(h, v, X0, Xd0, goal), atol=1e-14
    )
    cn, An = final_state_jacobian(h, v, X0, Xd0, goal)
    ct, At = final_state_jacobian(*t)
    np.testing.assert_array_equal(At.numpy(), An)
    np.testing.assert_allclose(ct.numpy(), cn, atol=1e-15)
