"""Discretization of the decoupled system ``Ẍ = v - C_dec f_c(Ẋ)`` over one sampling period.

Every function is batched over leading axes and runs on torch tensors (autograd passes) or numpy
arrays. ``X, Xd, v`` are ``(..., n)`` (task units, their rates and accelerations); ``h`` is
``(...,)`` (s), held per period.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pkmpipe.machine.base import Machine

Accel = Callable[[Any], Any]


def step_exact(X: Any, Xd: Any, v: Any, h: Any) -> tuple[Any, Any]:
    """Exact step for a constant acceleration ``v``: ``X + h Ẋ + ½ h² v``, ``Ẋ + h v``."""
    hh = h[..., None]
    return X + hh * Xd + 0.5 * hh * hh * v, Xd + hh * v


def _rk4_substep(X: Any, Xd: Any, dt: Any, acc: Accel) -> tuple[Any, Any, Any]:
    a1 = acc(Xd)
    a2 = acc(Xd + 0.5 * dt * a1)
    a3 = acc(Xd + 0.5 * dt * a2)
    a4 = acc(Xd + dt * a3)
    Xn = X + dt * Xd + dt * dt / 6.0 * (a1 + a2 + a3)
    Xdn = Xd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return Xn, Xdn, a1


def step_rk4(X: Any, Xd: Any, dt: Any, m: int, acc: Accel) -> tuple[Any, Any]:
    """Classical RK4 on ``m`` substeps of ``dt`` (shape ``(..., 1)``)."""
    for _ in range(m):
        X, Xd, _a = _rk4_substep(X, Xd, dt, acc)
    return X, Xd


def step_abm4(X: Any, Xd: Any, dt: Any, m: int, acc: Accel) -> tuple[Any, Any]:
    """Adams–Bashforth–Moulton 4 (PECE) on ``m`` substeps, history started by RK4.

    The input jumps at period boundaries, so the multistep history restarts in every period:
    the first three substeps are RK4, the rest ABM4 on the state ``(X, Ẋ)``.
    """
    fX: list[Any] = []  # derivatives of X (= Ẋ)
    fV: list[Any] = []  # derivatives of Ẋ (= Ẍ)
    for i in range(m):
        if i < 3:
            fX.append(Xd)
            fV.append(acc(Xd))
            X, Xd, _a = _rk4_substep(X, Xd, dt, acc)
            continue
        fX.append(Xd)
        fV.append(acc(Xd))
        # predictor (AB4); the acceleration depends on Ẋ only, so X needs no predictor
        Vp = Xd + dt / 24.0 * (55 * fV[-1] - 59 * fV[-2] + 37 * fV[-3] - 9 * fV[-4])
        # corrector (AM4)
        aP = acc(Vp)
        X = X + dt / 24.0 * (9 * Vp + 19 * fX[-1] - 5 * fX[-2] + fX[-3])
        Xd = Xd + dt / 24.0 * (9 * aP + 19 * fV[-1] - 5 * fV[-2] + fV[-3])
    return X, Xd


def step(
    X: Any, Xd: Any, v: Any, h: Any, machine: Machine, method: str = "exact", m: int = 8
) -> tuple[Any, Any]:
    """One sampling period of the decoupled system with ``v`` held; returns ``(X+, Ẋ+)``."""
    if method == "exact":
        if machine.decoupled_contact:
            raise ValueError("the exact step needs C_dec f_c = 0; use rk4 or abm4")
        return step_exact(X, Xd, v, h)

    def acc(xd: Any) -> Any:
        return machine.decoupled_acceleration(xd, v)

    dt = (h / m)[..., None]
    if method == "rk4":
        return step_rk4(X, Xd, dt, m, acc)
    if method == "abm4":
        return step_abm4(X, Xd, dt, m, acc)
    raise ValueError(f"unknown integrator {method!r}; allowed: exact, rk4, abm4")
