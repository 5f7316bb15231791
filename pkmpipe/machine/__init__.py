"""Machine model of the 2-DOF planar PKM: kinematics and dynamics as pure array functions."""

from pkmpipe.machine.dynamics import (
    coriolis,
    decoupling_force,
    forward_dynamics,
    gravity,
    inverse_dynamics,
    joint_friction,
    kinetic_energy,
    mass_matrix,
    mass_matrix_dx,
    task_contact_force,
)
from pkmpipe.machine.kinematics import (
    condition_number,
    forward_kinematics,
    inverse_kinematics,
    jacobian,
    jacobian_dx,
    joint_velocity,
    slope_terms,
)

__all__ = [
    "condition_number",
    "coriolis",
    "decoupling_force",
    "forward_dynamics",
    "forward_kinematics",
    "gravity",
    "inverse_dynamics",
    "inverse_kinematics",
    "jacobian",
    "jacobian_dx",
    "joint_friction",
    "joint_velocity",
    "kinetic_energy",
    "mass_matrix",
    "mass_matrix_dx",
    "slope_terms",
    "task_contact_force",
]
