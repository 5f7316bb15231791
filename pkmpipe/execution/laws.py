"""Force laws a controller applies over one sampling period (SPEC §3, §11).

Each law holds the period's planned acceleration ``v_k`` and the reference it starts from,
``(X_0, Ẋ_0)``; within the period, at time ``s`` into it, the reference is the exact step of
the decoupled system, ``X_ref(s) = X_0 + s Ẋ_0 + ½ s² v_k``, ``Ẋ_ref(s) = Ẋ_0 + s v_k``.

- :class:`ComputedTorque`: the model's decoupling law with task-space PD feedback on the
  reference, ``tau = decoupling_force_model(X, Ẋ, v_k + k_p (X_ref - X) + k_d (Ẋ_ref - Ẋ))``;
  gains 0 give the pure law. On a plant equal to the model and started on the reference, the
  feedback terms vanish and the plant follows the reference exactly.
- :class:`Feedforward`: the forces of the decoupling law along the reference, whatever the
  plant does (the plan replayed open loop).

Shapes: ``X_0, Ẋ_0, v`` ``(B, n)`` (m, m/s, m/s²); ``forces`` maps the reference and the
measured state at a time into the period, each ``(B, n)``, to forces ``(B, n_act)`` (N). Both follow the
:class:`pkmpipe.execution.plant.PeriodLaw` protocol.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmpipe.machine.base import Machine


def reference(
    X0: np.ndarray, Xd0: np.ndarray, v: np.ndarray, s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``X_ref(s)``, ``Ẋ_ref(s)`` ``(B, n)`` of the exact step from ``(X0, Xd0)`` under ``v``."""
    ss = s[:, None]
    return X0 + ss * Xd0 + 0.5 * ss * ss * v, Xd0 + ss * v


@dataclass(frozen=True)
class _Reference:
    """The period's reference: start state ``X0, Xd0`` and acceleration ``v``, ``(B, n)``."""

    model: Machine
    X0: np.ndarray
    Xd0: np.ndarray
    v: np.ndarray

    def reference(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return reference(self.X0, self.Xd0, self.v, s)


@dataclass(frozen=True)
class ComputedTorque(_Reference):
    """The decoupling law of ``model`` with PD feedback (gains ``kp`` 1/s², ``kd`` 1/s) on the
    reference."""

    kp: float = 0.0
    kd: float = 0.0

    def forces(self, Xr: np.ndarray, Xdr: np.ndarray, X: np.ndarray, Xd: np.ndarray) -> np.ndarray:
        v = self.v
        if self.kp != 0.0 or self.kd != 0.0:
            v = v + self.kp * (Xr - X) + self.kd * (Xdr - Xd)
        return np.asarray(self.model.decoupling_force(X, Xd, v))


@dataclass(frozen=True)
class Feedforward(_Reference):
    """The forces of ``model``'s decoupling law along the reference (no feedback)."""

    def forces(self, Xr: np.ndarray, Xdr: np.ndarray, X: np.ndarray, Xd: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.decoupling_force(Xr, Xdr, self.v))
