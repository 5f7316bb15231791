"""The plant: the machine a plan is executed on, with its own parameters and noise (SPEC §11).

The plant has the model's dynamics (SPEC §2) with its own ``machine.*`` values. Over each
sampling period a controller's force law (:class:`PeriodLaw`: ``tau_cmd = law.forces(X_ref,
Ẋ_ref, X_meas, Ẋ_meas)`` at every time into the period) is saturated at the force limits, multiplied by the
actuators' force error ``1 + force_noise · ε`` (``ε`` standard normal, one per actuator, held
over the period) and applied; the plant advances by its forward dynamics. The law sees the
state through the sensors: the true state plus the measurement error drawn at the period's
sample, held over the period (so a reference anchored on the measured state starts without a
jump).

Integration: adaptive Dormand–Prince 5(4) on each period (each move its own steps, so a move's
result does not depend on the batch it runs in), on the deviation ``e = X - X_ref(s)`` from
the law's reference ``X_ref(s) = X_0 + s Ẋ_0 + ½ s² v`` (known in closed form):
``ë = Ẍ(X_ref + e, Ẋ_ref + ė) - v``. The same ODE, but the integrator never sees the
reference's own motion: the error it controls is that of the deviation (none on a plant equal to
the model), and the stiff PD feedback acts on a small quantity. The cost integrands ride along
as two more states. Measured on the hardest cases (heavy plant, double friction, 2% force
noise, gains 2500 / 100): against a run with a 1000 times tighter tolerance, the default
``tolerance = 1e-12`` m per step leaves states within 4e-11 m and costs within 2e-9, with
about 10 times fewer force evaluations than fixed-step RK4 at 1 ms (which is needed for 1e-10 m).

Shapes: a batch of ``B`` moves; ``X, Xd`` ``(B, n)`` (m, m/s), forces ``(B, n_act)`` (N), times
``(B,)`` (s).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pkmpipe.config import Config, parse_override
from pkmpipe.exceptions import ConfigError
from pkmpipe.machine.base import Machine


class PeriodLaw(Protocol):
    """A controller's force law over one period and the reference it follows."""

    def reference(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``X_ref(s) = X_0 + s Ẋ_0 + ½ s² v``, ``Ẋ_ref(s)`` ``(B, n)`` at ``s`` ``(B,)`` (s)."""
        ...

    @property
    def v(self) -> np.ndarray:
        """The reference's acceleration ``(B, n)`` (m/s²)."""
        ...

    def forces(self, Xr: np.ndarray, Xdr: np.ndarray, X: np.ndarray, Xd: np.ndarray) -> np.ndarray:
        """Commanded actuator forces ``(B, n_act)`` (N) from the reference ``Xr, Xdr`` at a time
        into the period and the state measured then, ``X, Xd`` (each ``(B, n)``, m, m/s)."""
        ...


@dataclass(frozen=True)
class Plant:
    """The machine a plan is executed on.

    Attributes
    ----------
    machine : Machine
        Its true parameters (the model's, with the ``--plant-set`` overrides).
    tau_min, tau_max : tuple of float
        Force limits (N) the drives saturate at, per actuator.
    force_noise : float
        Relative standard deviation of each actuator's force error, drawn per period.
    sensor_noise_X, sensor_noise_Xd : float
        Standard deviation of the error of the measured position (m) and velocity (m/s).
    dt_max : float
        Largest integration step (s).
    tolerance : float
        Local error allowed per step on the position deviation (m); ``tolerance / TIME_SCALE``
        on the velocity (m/s) and on each cost integral.
    """

    machine: Machine
    tau_min: tuple[float, ...]
    tau_max: tuple[float, ...]
    force_noise: float = 0.0
    sensor_noise_X: float = 0.0
    sensor_noise_Xd: float = 0.0
    dt_max: float = 0.05
    tolerance: float = 1e-12

    @classmethod
    def of(cls, config: Config, machine: Machine | None = None) -> Plant:
        """The plant of ``config`` (limits and ``execute`` section) with ``machine``'s
        parameters (default: the model's own, a perfect plant)."""
        ex = config.execute
        return cls(
            machine=config.machine if machine is None else machine,
            tau_min=tuple(config.limits.tau_min),
            tau_max=tuple(config.limits.tau_max),
            force_noise=ex.force_noise,
            sensor_noise_X=ex.sensor_noise_X,
            sensor_noise_Xd=ex.sensor_noise_Xd,
            dt_max=ex.dt_max,
            tolerance=ex.tolerance,
        )

    @property
    def noisy(self) -> bool:
        return (self.force_noise, self.sensor_noise_X, self.sensor_noise_Xd) != (0.0, 0.0, 0.0)


def plant_machine(config: Config, overrides: Iterable[str]) -> Machine:
    """The model's machine (``config.machine``) with ``machine.key=value`` overrides applied.

    Raises :class:`ConfigError` naming the item for another section, an unknown key or a value
    the machine does not allow (e.g. a negative mass).
    """
    data = config.to_dict()
    for item in overrides:
        where = f"--plant-set {item}"
        section, key, value = parse_override(item, "--plant-set")
        if section != "machine":
            raise ConfigError(
                f"{where}: only machine.* keys set the plant (got section {section!r})"
            )
        if key == "kind":
            raise ConfigError(
                f"{where}: the plant is the model's machine (machine.kind = "
                f"{config.machine.kind}) with other parameters; machine.kind cannot change"
            )
        if key not in data["machine"]:
            raise ConfigError(
                f"{where}: unknown key machine.{key}; allowed: {', '.join(data['machine'])}"
            )
        data["machine"][key] = value
        try:
            Config.from_dict(data)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from e
    return Config.from_dict(data).machine


def scaled_friction(machine: Machine, factor: float) -> Machine:
    """``machine`` with its joint-friction coefficients (``machine.friction_keys``, e.g.
    ``F_v``, ``F_c``) times ``factor``."""
    if not (math.isfinite(factor) and factor >= 0.0):
        raise ConfigError(f"friction factor = {factor} is not allowed: it must be >= 0")
    scaled = {k: getattr(machine, k) * factor for k in machine.friction_keys}
    return dataclasses.replace(machine, **scaled)  # type: ignore[type-var]


def noise_draws(seed: int, n_moves: int, N: int, n_act: int, n: int) -> np.ndarray:
    """Standard normal draws of every move and period, ``(n_moves, N, n_act + 2 n)``: the
    actuators' force errors, then the position and velocity measurement errors.

    Move ``b`` draws from child ``b`` of ``SeedSequence(seed)``, so its noise does not depend on
    the other moves, and every controller run on a move meets the same noise.
    """
    children = np.random.SeedSequence(seed).spawn(n_moves)
    out = np.empty((n_moves, N, n_act + 2 * n))
    for b, child in enumerate(children):
        out[b] = np.random.default_rng(child).standard_normal((N, n_act + 2 * n))
    return out


@dataclass(frozen=True)
class PeriodNoise:
    """One period's noise of a batch: force gains ``1 + σ ε`` ``(B, n_act)`` and the
    measurement errors of ``X`` (m) and ``Ẋ`` (m/s), ``(B, n)`` each."""

    gain: np.ndarray
    error_X: np.ndarray
    error_Xd: np.ndarray

    @classmethod
    def of(cls, plant: Plant, draws: np.ndarray, n_act: int) -> PeriodNoise:
        """From the period's standard normal draws ``(B, n_act + 2 n)`` (:func:`noise_draws`)."""
        n = (draws.shape[1] - n_act) // 2
        return cls(
            1.0 + plant.force_noise * draws[:, :n_act],
            plant.sensor_noise_X * draws[:, n_act : n_act + n],
            plant.sensor_noise_Xd * draws[:, n_act + n :],
        )

    @classmethod
    def none(cls, B: int, n_act: int, n: int) -> PeriodNoise:
        return cls(np.ones((B, n_act)), np.zeros((B, n)), np.zeros((B, n)))


@dataclass(frozen=True)
class PeriodOutcome:
    """What one period did on a batch of moves.

    ``X, Xd`` ``(B, n)``: the true state at the period's end (m, m/s); ``tau_start``,
    ``tau_end`` ``(B, n_act)``: the forces applied at its start and end (N, after saturation
    and noise); ``saturation`` ``(B,)``: the worst commanded force over the period as a
    fraction of its limit (above 1: the drives saturated), sampled at every integration step's
    end (at most ``dt_max`` apart); ``effort`` ``(B,)``: the time
    integral of ``Σ_i (tau_i / tau_max,i)²`` over the period (s) and ``speed2`` ``(B,)`` that of
    ``|Ẋ|²`` (m²/s), along the motion (the integrands of the cost, eq. 17).
    """

    X: np.ndarray
    Xd: np.ndarray
    tau_start: np.ndarray
    tau_end: np.ndarray
    saturation: np.ndarray
    effort: np.ndarray
    speed2: np.ndarray


def saturation_ratio(tau: np.ndarray, tau_min: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Worst ``tau_i / tau_max,i`` (``tau_i >= 0``) or ``tau_i / tau_min,i`` over the actuators,
    ``tau.shape[:-1]``: at most 1 within the limits."""
    return np.where(tau >= 0.0, tau / tau_max, tau / tau_min).max(axis=-1)


#: Time (s) that turns the position tolerance into those of the velocity and the cost integrals.
TIME_SCALE = 0.01

#: Smallest step, as a fraction of the period (round-off of the time).
_MIN_STEP = 1e-12
#: Steps per period after which a move that has not finished it is given up (NaN: the loop
#: marks it diverged). A move near a singularity of the dynamics (a leg perpendicular to its
#: rail, where M(x) grows without bound) needs ever smaller steps; measured otherwise: at most
#: a few hundred steps per period.
MAX_STEPS = 2000

#: Dormand–Prince 5(4) (DOPRI5): nodes, stage coefficients, 5th-order weights (the 7th stage
#: is evaluated at the new point, first same as last) and the error weights ``b5 - b4``.
_C = (0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0)
_A = (
    (),
    (1 / 5,),
    (3 / 40, 9 / 40),
    (44 / 45, -56 / 15, 32 / 9),
    (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
    (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
    (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
)
_E = (71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40)


def advance(
    plant: Plant,
    X: np.ndarray,
    Xd: np.ndarray,
    h: np.ndarray,
    law: PeriodLaw,
    noise: PeriodNoise,
) -> PeriodOutcome:
    """Integrate the plant over one period of length ``h`` ``(B,)`` under ``law``.

    Adaptive Dormand–Prince 5(4) on the deviation from the law's reference and on the cost
    integrands, each move with its own steps (a move whose period is done takes null steps
    while the others finish). A step is accepted when its error estimate is within
    ``tolerance`` (m) on the position deviation, ``tolerance / TIME_SCALE`` on the velocity,
    ``tolerance / TIME_SCALE`` on each cost integral; steps are at most ``dt_max``.
    """
    tmin, tmax = np.asarray(plant.tau_min), np.asarray(plant.tau_max)
    B, n = X.shape
    v = law.v
    atol = np.concatenate(
        [np.full(n, plant.tolerance), np.full(n + 2, plant.tolerance / TIME_SCALE)]
    )

    def f(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The augmented system's rate at ``s``, the applied forces and the saturation ratio."""
        e, ed = y[:, :n], y[:, n : 2 * n]
        Xr, Xdr = law.reference(s)
        Xs, Xds = Xr + e, Xdr + ed
        cmd = law.forces(Xr, Xdr, Xs + noise.error_X, Xds + noise.error_Xd)
        tau = np.minimum(np.maximum(cmd, tmin), tmax) * noise.gain
        rate = np.concatenate(
            [
                ed,
                plant.machine.forward_dynamics(Xs, Xds, tau) - v,
                ((tau / tmax) ** 2).sum(-1, keepdims=True),
                (Xds * Xds).sum(-1, keepdims=True),
            ],
            axis=1,
        )
        return rate, tau, saturation_ratio(cmd, tmin, tmax)

    s = np.zeros(B)
    Xr, Xdr = law.reference(s)
    y = np.concatenate([X - Xr, Xd - Xdr, np.zeros((B, 2))], axis=1)
    k1, tau_start, worst = f(s, y)
    dt = np.minimum(h, plant.dt_max)
    live = h > 0.0
    for _ in range(MAX_STEPS):
        if not live.any():
            break
        d = np.where(live, np.minimum(dt, h - s), 0.0)
        ks = [k1]
        for c, a in zip(_C[1:], _A[1:], strict=True):
            yi = y + d[:, None] * sum(ai * ki for ai, ki in zip(a, ks, strict=False) if ai)
            ki, _, ri = f(s + c * d, yi)
            ks.append(ki)
        err = d[:, None] * sum(ei * ki for ei, ki in zip(_E, ks, strict=True) if ei)
        ratio = (np.abs(err) / atol).max(axis=1)
        # a non-finite state cannot be refined (the loop marks the move diverged), and a step
        # at round-off size is taken as it is
        ok = live & ((ratio <= 1.0) | ~np.isfinite(ratio) | (d <= _MIN_STEP * h))
        y = np.where(ok[:, None], yi, y)
        k1 = np.where(ok[:, None], ks[-1], k1)
        # the last stage is at the new point: the commanded force on the solution there (the
        # inner stages are not points of the solution, and under stiff feedback they stray)
        worst = np.where(ok, np.maximum(worst, ri), worst)
        s = np.where(ok, np.where(d >= h - s, h, s + d), s)
        with np.errstate(invalid="ignore", divide="ignore"):
            grow = np.clip(0.9 * np.maximum(ratio, 1e-10) ** -0.2, 0.2, 5.0)
        dt = np.where(live & np.isfinite(grow), np.minimum(d * grow, plant.dt_max), dt)
        live = s < h
    else:  # stalled (the plant is at a singularity of its dynamics): no end state
        y[live] = np.nan
    Xr, Xdr = law.reference(h)
    _, tau_end, _ = f(h, y)
    return PeriodOutcome(
        Xr + y[:, :n],
        Xdr + y[:, n : 2 * n],
        tau_start,
        tau_end,
        worst,
        y[:, 2 * n],
        y[:, 2 * n + 1],
    )
