"""Names and units of every quantity the pipeline records, derived from a machine's interface.

One home for the column names of the data set, the learned models' inputs and outputs, and
their units (SPEC §9). For a machine with task coordinates ``X = (x, y)``, actuators
``tau1, tau2`` and joints ``q1, q2`` (the biglide):

- state ``x, y`` and its rates ``xd, yd`` (:attr:`Machine.velocity_names`), the new control
  ``ax, ay``; a move's start ``x0, y0`` and goal ``xT, yT``, and the goal relative to the
  position ``xT-x, yT-y``;
- actuator forces ``tau1, tau2`` at the start of a period and ``tau1_end, tau2_end`` at its end;
  joints ``q1, q2`` and their rates ``q1d, q2d``; the period ``h`` and time ``t`` (s), ``kappa``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pkmpipe.machine.base import Machine

#: The period and the sample time (s).
PERIOD, TIME, KAPPA = "h", "t", "kappa"


def rate_unit(unit: str) -> str:
    """``m`` -> ``m/s``, ``rad`` -> ``rad/s``."""
    return f"{unit}/s"


def acceleration_unit(unit: str) -> str:
    """``m`` -> ``m/s²``, ``rad`` -> ``rad/s²``."""
    return f"{unit}/s²"


def acceleration_names(machine: Machine) -> tuple[str, ...]:
    """The new control ``v_k`` per task coordinate: ``a`` + name (``ax, ay``)."""
    return tuple(f"a{n}" for n in machine.task_names)


def _task(machine: Machine | Sequence[str]) -> tuple[str, ...]:
    return tuple(machine) if isinstance(machine, Sequence) else machine.task_names


def start_names(machine: Machine | Sequence[str]) -> tuple[str, ...]:
    """A move's start pose: name + ``0`` (``x0, y0``); a machine or its task names."""
    return tuple(f"{n}0" for n in _task(machine))


def goal_names(machine: Machine | Sequence[str]) -> tuple[str, ...]:
    """A move's goal pose: name + ``T`` (``xT, yT``); a machine or its task names."""
    return tuple(f"{n}T" for n in _task(machine))


def offset_names(machine: Machine) -> tuple[str, ...]:
    """The goal relative to the current pose: ``xT-x, yT-y``."""
    return tuple(f"{n}T-{n}" for n in machine.task_names)


def pair_columns(machine: Machine | Sequence[str]) -> tuple[str, ...]:
    """Columns of a table of moves: the start, then the goal (``x0, y0, xT, yT``); a machine
    or its task names."""
    return (*start_names(machine), *goal_names(machine))


def end_force_names(machine: Machine) -> tuple[str, ...]:
    """Actuator forces at the end of a period: name + ``_end`` (``tau1_end, tau2_end``)."""
    return tuple(f"{a}_end" for a in machine.actuator_names)


def joint_rate_names(machine: Machine) -> tuple[str, ...]:
    """Joint rates: name + ``d`` (``q1d, q2d``)."""
    return tuple(f"{j}d" for j in machine.joint_names)


def state_inputs(machine: Machine) -> tuple[str, ...]:
    """The paper's planner inputs, ``train.inputs = state``: the pose and its rates."""
    return (*machine.task_names, *machine.velocity_names)


def state_goal_inputs(machine: Machine) -> tuple[str, ...]:
    """``train.inputs = state+goal``: the state and the goal pose."""
    return (*state_inputs(machine), *goal_names(machine))


def model_outputs(machine: Machine) -> tuple[str, ...]:
    """What the planners learn: the forces over a period, and the period."""
    return (*machine.actuator_names, PERIOD)


def sample_columns(machine: Machine) -> tuple[str, ...]:
    """The float columns of the data set's ``samples`` table, in order (SPEC §9)."""
    return (
        TIME,
        *machine.task_names,
        *machine.velocity_names,
        *acceleration_names(machine),
        *machine.actuator_names,
        *end_force_names(machine),
        PERIOD,
        *machine.joint_names,
        *joint_rate_names(machine),
        KAPPA,
    )


def units(machine: Machine) -> dict[str, str]:
    """The unit of every name above (``""`` for ``kappa``)."""
    out: dict[str, str] = {TIME: "s", PERIOD: "s", KAPPA: ""}
    for i, (name, unit) in enumerate(zip(machine.task_names, machine.task_units, strict=True)):
        out[name] = unit
        out[machine.velocity_names[i]] = rate_unit(unit)
        out[f"a{name}"] = acceleration_unit(unit)
        for derived in (f"{name}0", f"{name}T", f"{name}T-{name}"):
            out[derived] = unit
    for name, unit in zip(machine.actuator_names, machine.actuator_units, strict=True):
        out[name] = out[f"{name}_end"] = unit
    for name, unit in zip(machine.joint_names, machine.joint_units, strict=True):
        out[name] = unit
        out[f"{name}d"] = rate_unit(unit)
    return out
