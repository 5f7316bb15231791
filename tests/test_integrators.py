"""Integrators of the decoupled system (SPEC §3): exact, RK4 and ABM4 against closed forms.

Without contact (or with ``C_dec = 0``) the acceleration is the held ``v``: all three steps are
the parabola ``X + h Ẋ + ½ h² v``. With a linear contact force ``f_c = C_v Ẋ`` and a diagonal
``C_dec`` every axis obeys ``ẍ = v - λ ẋ`` with ``λ = d c``, whose solution is written out here
by hand (``ẋ(t) = v/λ + (ẋ0 - v/λ) e^{-λ t}``).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
import torch

from pkmpipe.config import MachineConfig
from pkmpipe.ocp.integrators import step, step_abm4, step_exact, step_rk4

C_V = (800.0, 1500.0)  # N s/m
C_DEC = (4e-3, 2e-3)  # (m/s²)/N
LAM = np.array([C_V[0] * C_DEC[0], C_V[1] * C_DEC[1]])  # 1/s

X0 = np.array([[0.1, -1.2], [-0.4, -0.9], [0.6, -1.6]])
XD0 = np.array([[0.05, -0.1], [0.0, 0.0], [-0.2, 0.15]])
V = np.array([[0.3, -0.2], [-0.5, 0.8], [0.0, 1.1]])
H = np.array([0.3, 0.12, 0.45])


def _contact_machine() -> MachineConfig:
    return dataclasses.replace(MachineConfig(), C_v=C_V, C_d=(0.0, 0.0), C_dec=C_DEC)


def _parabola(X0, Xd0, v, h):
    hh = h[:, None]
    return X0 + hh * Xd0 + 0.5 * hh**2 * v, Xd0 + hh * v


def _exponential(X0, Xd0, v, h, lam):
    """Closed-form solution of ``ẍ = v - λ ẋ`` per axis at time ``h``."""
    t = h[:, None]
    vinf = v / lam
    e = np.exp(-lam * t)
    return X0 + vinf * t + (Xd0 - vinf) * (1.0 - e) / lam, vinf + (Xd0 - vinf) * e


@pytest.mark.parametrize(
    "machine",
    [
        MachineConfig(),
        # contact force on, but not fed back (C_dec = 0): still Ẍ = v
        dataclasses.replace(MachineConfig(), C_v=C_V, C_d=(30.0, 20.0)),
        # C_dec set, but no contact force: still Ẍ = v
        dataclasses.replace(MachineConfig(), C_dec=C_DEC),
    ],
    ids=["no-contact", "contact-no-feedback", "feedback-no-contact"],
)
@pytest.mark.parametrize("method", ["exact", "rk4", "abm4"])
@pytest.mark.parametrize("m", [1, 3, 8])
def test_all_methods_are_the_parabola_without_feedback(machine, method, m):
    Xe, Xde = _parabola(X0, XD0, V, H)
    X, Xd = step(X0, XD0, V, H, machine, method, m)
    np.testing.assert_allclose(X, Xe, rtol=0, atol=1e-15)
    np.testing.assert_allclose(Xd, Xde, rtol=0, atol=1e-15)


def test_step_exact_by_hand():
    X, Xd = step_exact(
        np.array([1.0, 2.0]), np.array([0.5, -1.0]), np.array([2.0, 4.0]), np.array(0.5)
    )
    # x: 1 + 0.5*0.5 + 0.5*0.25*2 = 1.5;  y: 2 - 0.5 + 0.5*0.25*4 = 2.0
    np.testing.assert_allclose(X, [1.5, 2.0], rtol=0, atol=1e-15)
    np.testing.assert_allclose(Xd, [1.5, 1.0], rtol=0, atol=1e-15)


@pytest.mark.parametrize("method", ["rk4", "abm4"])
def test_torch_and_numpy_agree(method):
    machine = _contact_machine()
    Xn, Xdn = step(X0, XD0, V, H, machine, method, 8)
    t = {
        k: torch.tensor(a, dtype=torch.float64)
        for k, a in {"X": X0, "Xd": XD0, "v": V, "h": H}.items()
    }
    Xt, Xdt = step(t["X"], t["Xd"], t["v"], t["h"], machine, method, 8)
    np.testing.assert_allclose(Xt.numpy(), Xn, rtol=0, atol=1e-14)
    np.testing.assert_allclose(Xdt.numpy(), Xdn, rtol=0, atol=1e-14)


@pytest.mark.parametrize("method", ["rk4", "abm4"])
def test_linear_contact_matches_exponential_to_fourth_order(method):
    machine = _contact_machine()
    Xe, Xde = _exponential(X0, XD0, V, H, LAM)
    errors = []
    for m in (8, 16, 32):
        X, Xd = step(X0, XD0, V, H, machine, method, m)
        errors.append(max(np.abs(X - Xe).max(), np.abs(Xd - Xde).max()))
    # the default m = 8 is already accurate (λ h reaches 1.35 here)
    assert errors[0] < 5e-6, errors
    # halving the substep divides the error by ~2^4
    for coarse, fine in itertools.pairwise(errors):
        assert 13.0 < coarse / fine < 20.0, errors
    # and it is not exact: the test does see the contact term
    assert errors[-1] > 1e-13


@pytest.mark.parametrize("method", ["rk4", "abm4"])
def test_linear_contact_is_not_the_parabola(method):
    """Sanity of the test problem: the feedback changes the state far above the error."""
    machine = _contact_machine()
    _X, Xd = step(X0, XD0, V, H, machine, method, 8)
    _Xp, Xdp = _parabola(X0, XD0, V, H)
    assert np.abs(Xd - Xdp).max() > 1e-2


def test_low_level_steps_take_substep_arrays():
    machine = _contact_machine()
    Xe, Xde = _exponential(X0, XD0, V, H, LAM)

    def acc(xd):
        return V - np.asarray(C_DEC) * np.asarray(C_V) * xd

    for fn in (step_rk4, step_abm4):
        X, Xd = fn(X0, XD0, (H / 32)[:, None], 32, acc)
        np.testing.assert_allclose(X, Xe, rtol=0, atol=1e-8)
        np.testing.assert_allclose(Xd, Xde, rtol=0, atol=1e-8)
    # step() is the same thing with the machine's own contact model
    X, Xd = step(X0, XD0, V, H, machine, "rk4", 32)
    np.testing.assert_allclose(X, step_rk4(X0, XD0, (H / 32)[:, None], 32, acc)[0], atol=1e-15)


def test_exact_step_refuses_contact_feedback():
    with pytest.raises(ValueError, match="exact step needs C_dec f_c = 0"):
        step(X0, XD0, V, H, _contact_machine(), "exact")


def test_unknown_method_is_an_error():
    with pytest.raises(ValueError, match="unknown integrator 'euler'"):
        step(X0, XD0, V, H, _contact_machine(), "euler")
