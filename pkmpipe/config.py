"""Configuration: one frozen dataclass per concern, TOML load/dump, ``section.key=value`` overrides.

Every default is the one of ``SPEC.md``. The configuration is loaded once at the CLI edge
and passed down explicitly; nothing here is global or mutable.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from pkmpipe.exceptions import ConfigError, shown
from pkmpipe.machine.base import Machine
from pkmpipe.machine.biglide import Biglide
from pkmpipe.machine.registry import DEFAULT_KIND, kind_defaults, kinds, machine_class
from pkmpipe.resources import BYTES_PER_N2, solve_memory

Pair = tuple[float, float]

#: Upper bound of ``problem.N`` (and of ``evaluate.table2_N``): ALD's Newton steps use dense
#: ((1 + d) N)² matrices, so a solve needs ~``BYTES_PER_N2``·N² of memory (planar machines) and
#: ~N³ time per iteration (N = 1000: ~1 GB and minutes per trajectory); the paper uses N = 10-30.
MAX_N = 1000
#: Upper bound of ``dataset.n_trajectories``: the data set is assembled in memory, ~180 B per
#: sample (one million trajectories of N = 20: ~3.6 GB), and at ~0.1-1 CPU-s per trajectory.
MAX_TRAJECTORIES = 1_000_000
#: Upper bound of ``problem.substeps``: integrator sub-steps per period (beyond it the step
#: error is far below round-off and the rollout only slower).
MAX_SUBSTEPS = 1000
#: Every integer setting fits in 64 bits (signed); seeds are non-negative.
MAX_INT = MAX_SEED = 2**63 - 1

#: The paper's machine's parameters (the default ``[machine]`` section); any
#: :class:`~pkmpipe.machine.base.Machine` is a ``[machine]`` section.
MachineConfig = Biglide


@dataclass(frozen=True)
class WorkspaceConfig:
    """Admissible box of the task coordinates ``X`` (units of the machine's task coordinates).

    ``names`` are the machine's task coordinates, ``lower`` and ``upper`` the box, per name.
    Configuration keys: ``<name>_min`` and ``<name>_max`` per task coordinate (``x_min``,
    ``x_max``, ``y_min``, ``y_max`` for a planar machine); the same names read as attributes
    (``workspace.x_min``).
    """

    names: tuple[str, ...] = ("x", "y")
    lower: tuple[float, ...] = (-0.8, -1.72)
    upper: tuple[float, ...] = (0.8, -0.72)

    @classmethod
    def box(cls, **bounds: tuple[float, float]) -> WorkspaceConfig:
        """``WorkspaceConfig.box(x=(-0.5, 0.5), y=(-1.6, -0.9))``: names in argument order."""
        names = tuple(bounds)
        return cls(
            names,
            tuple(float(b[0]) for b in bounds.values()),
            tuple(float(b[1]) for b in bounds.values()),
        )

    @property
    def n(self) -> int:
        """Number of task coordinates."""
        return len(self.names)

    def items(self) -> dict[str, float]:
        """The configuration keys and values: ``<name>_min``, ``<name>_max`` per coordinate."""
        out: dict[str, float] = {}
        for name, lo, hi in zip(self.names, self.lower, self.upper, strict=True):
            out[f"{name}_min"], out[f"{name}_max"] = lo, hi
        return out

    def __getattr__(self, key: str) -> float:
        # x_min, y_max, ...: only for the box's own names (dataclass fields never get here)
        if key.startswith("_") or key in ("names", "lower", "upper"):
            raise AttributeError(key)
        name, _, bound = key.rpartition("_")
        if bound in ("min", "max") and name in self.names:
            i = self.names.index(name)
            return (self.lower if bound == "min" else self.upper)[i]
        raise AttributeError(f"{type(self).__name__} has no attribute {key!r}")

    def validate(self) -> None:
        if not (len(self.names) == len(self.lower) == len(self.upper)) or not self.names:
            raise ConfigError(
                f"workspace: {len(self.names)} names for {len(self.lower)} lower and "
                f"{len(self.upper)} upper bounds; they must match"
            )
        for key, value in self.items().items():
            if not math.isfinite(value):
                raise ConfigError(
                    f"workspace.{key} = {value} is not allowed: expected a finite number"
                )
        for name, lo, hi in zip(self.names, self.lower, self.upper, strict=True):
            if hi <= lo:
                raise ConfigError(
                    f"workspace.{name}_max = {hi} must exceed workspace.{name}_min = {lo}"
                )

    def contains(self, X: Iterable[float]) -> bool:
        """Whether the pose ``X`` (``(n,)``) lies in the box (bounds included)."""
        return all(lo <= x <= hi for x, lo, hi in zip(X, self.lower, self.upper, strict=True))


@dataclass(frozen=True)
class LimitsConfig:
    """Constraint limits: periods (s), forces per actuator (N or N·m), velocity and acceleration
    per task axis (m/s and m/s² on linear axes; ``omega_max`` rad/s and ``alpha_max`` rad/s² on
    angular ones, keys only for machines that have angular axes), conditioning, travel time (s),
    passage tolerance (m)."""

    h_min: float = 0.005
    h_max: float = 0.7
    tau_min: tuple[float, ...] = (-550.0, -700.0)
    tau_max: tuple[float, ...] = (550.0, 700.0)
    v_max: float = 0.2
    a_max: float = 2.0
    kappa_min: float = 1.0
    kappa_max: float = 50.0
    T_max: float = 10.0
    tol_pass: float = 1e-3
    omega_max: float = 0.5
    alpha_max: float = 2.0

    #: Keys that exist only for a machine with angular task coordinates.
    ANGULAR_KEYS: ClassVar[tuple[str, ...]] = ("omega_max", "alpha_max")

    def validate(self) -> None:
        _positive(
            self,
            "limits",
            ("h_min", "h_max", "v_max", "a_max", "kappa_max", "T_max", "omega_max", "alpha_max"),
        )
        _nonnegative(self, "limits", ("kappa_min", "tol_pass"))
        _finite_pair(self, "limits", "tau_min")
        _finite_pair(self, "limits", "tau_max")
        if self.h_max < self.h_min:
            raise ConfigError(
                f"limits.h_max = {self.h_max} must be at least limits.h_min = {self.h_min}"
            )
        if self.kappa_max <= max(self.kappa_min, 1.0):
            raise ConfigError(
                f"limits.kappa_max = {self.kappa_max} must exceed limits.kappa_min = "
                f"{self.kappa_min} and 1 (a condition number is at least 1)"
            )
        if len(self.tau_min) != len(self.tau_max):
            raise ConfigError(
                f"limits.tau_min = {list(self.tau_min)} and limits.tau_max = "
                f"{list(self.tau_max)} must have one value per actuator each"
            )
        for i, (lo, hi) in enumerate(zip(self.tau_min, self.tau_max, strict=True)):
            if not lo < 0.0 < hi:
                raise ConfigError(
                    f"limits.tau_min[{i}] = {lo} and limits.tau_max[{i}] = {hi} must satisfy "
                    "tau_min < 0 < tau_max (the machine must be able to stop)"
                )

    def velocity_limits(self, machine: Machine) -> tuple[float, ...]:
        """Per task axis: ``v_max`` on linear axes, ``omega_max`` on angular ones."""
        return tuple(self.omega_max if a else self.v_max for a in machine.angular_axes)

    def acceleration_limits(self, machine: Machine) -> tuple[float, ...]:
        """Per task axis: ``a_max`` on linear axes, ``alpha_max`` on angular ones."""
        return tuple(self.alpha_max if a else self.a_max for a in machine.angular_axes)


@dataclass(frozen=True)
class CostConfig:
    """Weights of the time-energy criterion (SPEC eq. 17) and its quadrature."""

    w_e: float = 1.0
    w_v: float = 1.0
    w_t: float = 1.0
    quadrature: str = "interval"

    def validate(self) -> None:
        _nonnegative(self, "cost", ("w_e", "w_v", "w_t"))
        _choice(self, "cost", "quadrature", ("interval", "left"))
        if self.w_e + self.w_v + self.w_t <= 0.0:
            raise ConfigError("cost.w_e + cost.w_v + cost.w_t = 0: at least one weight must be > 0")


@dataclass(frozen=True)
class ProblemConfig:
    """Transcription: number of sampling periods and the integrator of the decoupled system."""

    N: int = 20
    integrator: str = "exact"
    substeps: int = 8

    def validate(self) -> None:
        if self.N < 2:
            raise ConfigError(f"problem.N = {self.N} is not allowed: it must be at least 2")
        if self.N > MAX_N:
            raise ConfigError(
                f"problem.N = {self.N} is not allowed: at most {MAX_N} (ALD needs "
                f"~{BYTES_PER_N2} B·N² of memory per trajectory, {_bytes(solve_memory(self.N))} "
                "here, and ~N³ time per iteration)"
            )
        if not 1 <= self.substeps <= MAX_SUBSTEPS:
            raise ConfigError(
                f"problem.substeps = {self.substeps} must lie in [1, {MAX_SUBSTEPS}] "
                "(integrator sub-steps per period)"
            )
        _choice(self, "problem", "integrator", ("exact", "rk4", "abm4"))


@dataclass(frozen=True)
class SolverConfig:
    """ALD parameters (SPEC §5): tolerances, penalty schedule and iteration caps."""

    omega_star: float = 1e-7
    eta_star: float = 1e-7
    mu0: float = 10.0
    mu_growth: float = 10.0
    mu_max: float = 1e12
    max_outer: int = 30
    max_inner: int = 200
    batch_size: int = 100  # trajectories solved together; larger batches amortize overhead
    #: the cold start: ``equal`` periods (SPEC §5) or the time-optimal ``cruise`` trapezoid of a
    #: straight move from rest (:func:`pkmpipe.ocp.initial.cruise_guess`)
    initial: str = "equal"
    #: the Newton model sees the inactive inequalities within this of their kink (scaled,
    #: ``0``: none; :mod:`pkmpipe.ald.kinks`)
    kink_band: float = 0.0

    def validate(self) -> None:
        _positive(self, "solver", ("omega_star", "eta_star", "mu0", "mu_max"))
        _choice(self, "solver", "initial", ("equal", "cruise"))
        _nonnegative(self, "solver", ("kink_band",))
        if not 1.2 <= self.mu_growth <= 10.0:
            raise ConfigError(
                f"solver.mu_growth = {self.mu_growth} is not allowed: it must lie in [1.2, 10]"
            )
        for name in ("max_outer", "max_inner", "batch_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"solver.{name} = {getattr(self, name)} must be at least 1")


@dataclass(frozen=True)
class DatasetConfig:
    """Random start/goal pairs (SPEC §6) and the split by trajectory."""

    n_trajectories: int = 200
    seed: int = 2024
    min_distance: float = 0.2
    train_fraction: float = 0.8
    test_fraction: float = 0.1

    def validate(self) -> None:
        if not 1 <= self.n_trajectories <= MAX_TRAJECTORIES:
            raise ConfigError(
                f"dataset.n_trajectories = {self.n_trajectories} must lie in "
                f"[1, {MAX_TRAJECTORIES}] (the data set is assembled in memory, ~180 B per "
                "sample, and each trajectory takes ~0.1-1 CPU-s to plan)"
            )
        _seed(self, "dataset")
        _nonnegative(self, "dataset", ("min_distance",))
        for name in ("train_fraction", "test_fraction"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"dataset.{name} = {value} must lie in [0, 1]")
        if self.train_fraction + self.test_fraction > 1.0:
            raise ConfigError(
                f"dataset.train_fraction + dataset.test_fraction = "
                f"{self.train_fraction + self.test_fraction} must not exceed 1"
            )


@dataclass(frozen=True)
class ClusterConfig:
    """Subtractive clustering (Chiu 1994, MATLAB ``subclust``); paper parameters."""

    radius: float = 0.9
    squash_factor: float = 0.5
    accept_ratio: float = 1.0
    reject_ratio: float = 0.7
    block_size: int = 256  # rows per block of the potentials: tiles of 256 x 1024 doubles

    def validate(self) -> None:
        _positive(self, "cluster", ("radius", "squash_factor"))
        for name in ("accept_ratio", "reject_ratio"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"cluster.{name} = {value} must lie in [0, 1]")
        if self.reject_ratio > self.accept_ratio:
            raise ConfigError(
                f"cluster.reject_ratio = {self.reject_ratio} must not exceed "
                f"cluster.accept_ratio = {self.accept_ratio}"
            )
        if self.block_size < 1:
            raise ConfigError(f"cluster.block_size = {self.block_size} must be at least 1")


@dataclass(frozen=True)
class TrainConfig:
    """NeFuMOP training (SPEC §7): inputs, consequent kind, epochs, LM premise step and damping.

    ``premise_step``: ``varpro`` (LM on the premises with the consequents eliminated by the
    least squares, Kaufman's projected Jacobian) or ``alternating`` (LM with the epoch's
    consequents held).

    ``goal_frame`` (``state+goal`` only): ``offset`` (default) feeds the premises the goal
    relative to the current position, ``xT - x, yT - y``; ``absolute`` the goal itself. Same
    information (a fixed linear map, kept in the model: the planner still takes
    ``x, y, xd, yd, xT, yT``); clustering works in the same features.
    """

    inputs: str = "state"
    goal_frame: str = "offset"
    consequent: str = "tsukamoto"
    epochs: int = 50
    #: Tikhonov weight on the consequents (absolute, beside the residual sum of squares); see
    #: :class:`~pkmpipe.fuzzy.nefumop.NeFuMOP`.
    ridge: float = 1e-4
    lm_damping: float = 1e-2
    premise_step: str = "varpro"
    seed: int = 0

    def validate(self) -> None:
        _choice(self, "train", "inputs", ("state", "state+goal"))
        _choice(self, "train", "goal_frame", ("offset", "absolute"))
        _choice(self, "train", "consequent", ("tsukamoto", "sugeno"))
        _choice(self, "train", "premise_step", ("varpro", "alternating"))
        if self.epochs < 1:
            raise ConfigError(f"train.epochs = {self.epochs} must be at least 1")
        _seed(self, "train")
        _nonnegative(self, "train", ("ridge",))
        _positive(self, "train", ("lm_damping",))


#: Proposal models the online planner can train (SPEC §10 stage 1).
PROPOSAL_MODELS = ("rbf", "knn", "mlp", "nefumop")


@dataclass(frozen=True)
class OnlineConfig:
    """The multi-stage online planner (SPEC §10): proposal models, repair margins.

    ``models``: the proposal models ``pkm train`` fits on the data set. The planner proposes
    with the one that plans best on the checking split (highest share feasible, then lowest
    median cost ratio to the ALD optima), or with ``ensemble = true`` with every one of them
    per move, keeping the cheapest verified plan.
    ``speed_margin``, ``force_margin``: the learned stage keeps velocities and forces this
    fraction inside their limits (repair, :mod:`pkmpipe.online.repair`). ``n_components``:
    size of the principal-component basis of the trajectories (MLP and NeFuMOP outputs).
    ``nefumop_radius``: cluster radius of the proposal NeFuMOP's rules (the other NeFuMOP
    settings are those of ``train``). ``knn_neighbors``: moves averaged by the k-NN proposal
    (inverse-distance weights).
    """

    models: tuple[str, ...] = PROPOSAL_MODELS
    ensemble: bool = False
    speed_margin: float = 0.01
    force_margin: float = 0.01
    repair_rounds: int = 5
    n_components: int = 20
    nefumop_radius: float = 0.5
    knn_neighbors: int = 8
    mlp_epochs: int = 3000
    seed: int = 0

    def validate(self) -> None:
        if not self.models:
            raise ConfigError("online.models = [] is not allowed: list at least one model")
        for m in self.models:
            if m not in PROPOSAL_MODELS:
                raise ConfigError(
                    f"online.models: {m!r} is not allowed; allowed: {', '.join(PROPOSAL_MODELS)}"
                )
        if len(set(self.models)) != len(self.models):
            raise ConfigError(f"online.models = {list(self.models)} lists a model twice")
        for name in ("speed_margin", "force_margin"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value < 0.5):
                raise ConfigError(f"online.{name} = {value} must lie in [0, 0.5)")
        _positive(self, "online", ("nefumop_radius",))
        for name in ("repair_rounds", "n_components", "knn_neighbors", "mlp_epochs"):
            if getattr(self, name) < 1:
                raise ConfigError(f"online.{name} = {getattr(self, name)} must be at least 1")


@dataclass(frozen=True)
class EvaluateConfig:
    """Evaluation stage: perturbation of the testing inputs and its seed; the plants of the
    robustness section (SPEC §11): EE masses (kg) and factors on the joint friction
    (``F_v``, ``F_c``); both empty: no robustness section."""

    perturbation: float = 0.05
    seed: int = 7
    table2_N: tuple[int, ...] = (10, 20, 30)
    robustness_m_ee: tuple[float, ...] = (150.0, 175.0, 200.0, 225.0, 250.0)
    robustness_friction: tuple[float, ...] = (0.5, 2.0)

    def validate(self) -> None:
        _nonnegative(self, "evaluate", ("perturbation",))
        _seed(self, "evaluate")
        if not self.table2_N or any(not 2 <= n <= MAX_N for n in self.table2_N):
            raise ConfigError(
                f"evaluate.table2_N = {list(self.table2_N)} must list sample counts in "
                f"[2, {MAX_N}] (the bound of problem.N)"
            )
        if any(not (math.isfinite(m) and m > 0.0) for m in self.robustness_m_ee):
            raise ConfigError(
                f"evaluate.robustness_m_ee = {list(self.robustness_m_ee)} must list masses > 0"
            )
        if any(not (math.isfinite(f) and f >= 0.0) for f in self.robustness_friction):
            raise ConfigError(
                f"evaluate.robustness_friction = {list(self.robustness_friction)} must list "
                "factors >= 0"
            )


@dataclass(frozen=True)
class ExecuteConfig:
    """Execution of plans on a plant that differs from the model (SPEC §11).

    ``kp`` (1/s²) and ``kd`` (1/s): task-space PD gains of the computed-torque law on the
    re-planned reference within each period (0, 0: the pure decoupling law).
    ``force_noise``: relative standard deviation of each actuator's force error, drawn per
    period (Gaussian, seeded by ``seed``). ``sensor_noise_X`` (m), ``sensor_noise_Xd`` (m/s):
    standard deviation of the error of the state measured at each sample (held over the
    period). ``dt_max`` (s): largest step of the plant's integration (adaptive Dormand–Prince);
    ``tolerance`` (m): its local error bound per step on the position. ``min_free``: the
    fewest periods a re-plan projects (2 at least: the final state is 2 n equations, a period
    has n unknowns); in the last ``min_free - 1`` periods the controller tracks the last plan.
    ``force_reserve``: share of every force limit a re-plan keeps free for the feedback (its
    periods stretched where the model's forces pass ``1 - force_reserve`` of a limit).
    """

    kp: float = 2500.0
    kd: float = 100.0
    force_noise: float = 0.0
    sensor_noise_X: float = 0.0
    sensor_noise_Xd: float = 0.0
    seed: int = 0
    dt_max: float = 0.05
    tolerance: float = 1e-12
    min_free: int = 2
    force_reserve: float = 0.1

    def validate(self) -> None:
        _nonnegative(self, "execute", ("kp", "kd", "sensor_noise_X", "sensor_noise_Xd"))
        _positive(self, "execute", ("dt_max", "tolerance"))
        if not (math.isfinite(self.force_noise) and 0.0 <= self.force_noise <= MAX_FORCE_NOISE):
            raise ConfigError(
                f"execute.force_noise = {self.force_noise} is not allowed: it must lie in "
                f"[0, {MAX_FORCE_NOISE}]"
            )
        if self.seed < 0:
            raise ConfigError(f"execute.seed = {self.seed} must be a non-negative integer")
        if not 0.0 <= self.force_reserve < 1.0:
            raise ConfigError(
                f"execute.force_reserve = {self.force_reserve} is not allowed: it must lie in "
                "[0, 1)"
            )
        if self.min_free < 2:
            raise ConfigError(
                f"execute.min_free = {self.min_free} is not allowed: it must be at least 2 "
                "(one period cannot meet both the final position and rest)"
            )


#: Largest relative actuator-force noise ``execute.force_noise`` accepts.
MAX_FORCE_NOISE = 0.5


@dataclass(frozen=True)
class Config:
    """The whole configuration; each section is validated on construction.

    ``machine`` is the machine itself (:class:`~pkmpipe.machine.base.Machine`, a frozen
    dataclass whose fields are the ``machine.*`` keys); ``machine.kind`` picks its class and
    brings the kind's defaults for the other sections (:func:`kind_config`). The workspace box,
    force limits and axis limits are laid out by the machine's task coordinates and actuators.
    """

    machine: Machine = field(default_factory=Biglide)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    cost: CostConfig = field(default_factory=CostConfig)
    problem: ProblemConfig = field(default_factory=ProblemConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    online: OnlineConfig = field(default_factory=OnlineConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    execute: ExecuteConfig = field(default_factory=ExecuteConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.machine, Machine):
            raise ConfigError(f"machine = {self.machine!r} is not a machine")
        for f in dataclasses.fields(self):
            getattr(self, f.name).validate()
        _check_machine(self)

    def replace(self, **sections: Any) -> Config:
        """A copy with whole sections replaced (``dataclasses.replace``)."""
        return dataclasses.replace(self, **sections)

    def with_overrides(self, overrides: Iterable[str]) -> Config:
        """A copy with ``section.key=value`` overrides applied (value parsed as TOML).

        An override of ``machine.kind`` starts from the new kind's defaults (:func:`kind_config`)
        and keeps this configuration's values that differ from its own kind's defaults (those
        are the ones somebody set), then applies the overrides.
        """
        parsed = [(item, *parse_override(item)) for item in overrides]
        kind = self.machine.kind
        for _item, section, key, value in parsed:
            if (section, key) == ("machine", "kind"):
                kind = value
        if kind == self.machine.kind:
            data = self.to_dict()
        else:
            data = _difference(self.to_dict(), kind_config(self.machine.kind).to_dict())
        _apply(data, parsed, kind)
        return Config.from_dict(data)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """``section -> {key: value}`` in configuration terms (lists for tuples)."""
        return {
            f.name: _section_items(f.name, getattr(self, f.name), self.machine)
            for f in dataclasses.fields(self)
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Config:
        """Build from ``section -> {key: value}``; keys left out take the defaults of the kind
        ``machine.kind`` names (``biglide`` if none): :func:`kind_config`."""
        known = [f.name for f in dataclasses.fields(cls)]
        for name, values in data.items():
            if name not in known:
                raise ConfigError(
                    f"unknown configuration section {name!r}; allowed: {', '.join(known)}"
                )
            if not isinstance(values, Mapping):
                raise ConfigError(f"configuration section {name!r} must be a table")
        machine_values = dict(data.get("machine", {}))
        kind = machine_values.pop("kind", DEFAULT_KIND)
        if not isinstance(kind, str):
            raise ConfigError(
                f"machine.kind = {kind!r} is not allowed; allowed: {', '.join(kinds())}"
            )
        machine_cls = machine_class(kind)
        defaults = kind_defaults(kind)
        merged = {name: {**defaults.get(name, {}), **data.get(name, {})} for name in known}
        merged["machine"] = {**defaults.get("machine", {}), **machine_values}
        machine = _build_section("machine", machine_cls, merged["machine"], kind=kind)
        sections: dict[str, Any] = {"machine": machine}
        for f in dataclasses.fields(cls):
            if f.name == "machine":
                continue
            sections[f.name] = _build_named(f, merged[f.name], machine)
        return cls(**sections)

    def to_toml(self) -> str:
        """The complete configuration as TOML (loads back to an equal configuration)."""
        lines: list[str] = []
        for section, values in self.to_dict().items():
            lines.append(f"[{section}]")
            lines.extend(f"{key} = {_toml_value(value)}" for key, value in values.items())
            lines.append("")
        return "\n".join(lines)

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of the configuration (first 16 hex digits)."""
        text = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def kind_config(kind: str) -> Config:
    """The complete default configuration of ``machine.kind = kind``: the machine class's
    defaults, and the other sections' defaults with the kind's own (``*_DEFAULTS``) on top."""
    return Config.from_dict({"machine": {"kind": kind}})


def load_config(path: Path | str | None = None, overrides: Iterable[str] = ()) -> Config:
    """Defaults, then the TOML file at ``path`` (if any), then ``section.key=value`` overrides.

    The defaults are those of the kind the file and the overrides name (``machine.kind``);
    every value the file or an override sets is kept, whatever the kind.
    """
    data: dict[str, dict[str, Any]] = {}
    if path is not None:
        path = Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ConfigError(f"--config {path}: cannot read the file ({e.strerror})") from e
        except UnicodeDecodeError as e:
            raise ConfigError(
                f"--config {path}: not a text (UTF-8) file: {e.reason} at byte {e.start}"
            ) from e
        try:
            loaded = _toml_loads(text, f"--config {path}")
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(f"--config {path}: not valid TOML ({e})") from e
        try:
            Config.from_dict(loaded)  # the file alone must be valid (errors name its keys)
        except ConfigError as e:
            raise ConfigError(f"--config {path}: {e}") from None
        data = {name: dict(values) for name, values in loaded.items()}
    parsed = [(item, *parse_override(item)) for item in overrides]
    kind = data.get("machine", {}).get("kind", DEFAULT_KIND)
    for _item, section, key, value in parsed:
        if (section, key) == ("machine", "kind"):
            kind = value
    _apply(data, parsed, kind)
    return Config.from_dict(data)


def parse_override(item: str, option: str = "--set") -> tuple[str, str, Any]:
    """Split ``section.key=value``; the value is read as a TOML literal, else as a string.
    Errors name ``option``, the command-line option that gave ``item``."""
    name, sep, raw = item.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"{option} {item!r}: expected section.key=value, e.g. limits.T_max=8")
    raw = raw.strip()
    try:
        value = _toml_loads(f"v = {raw}", f"{option} {name.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return section, key.strip(), value


def _toml_loads(text: str, where: str) -> dict[str, Any]:
    """``tomllib.loads``, with Python's limit on integer digits as a :class:`ConfigError`."""
    try:
        return tomllib.loads(text)
    except ValueError as e:
        if isinstance(e, tomllib.TOMLDecodeError) or "digits" not in str(e):
            raise
        raise ConfigError(
            f"{where}: an integer has more than {sys.get_int_max_str_digits()} digits; no "
            "setting needs that many"
        ) from None


# --- internals -------------------------------------------------------------------------------


def _apply(
    data: dict[str, dict[str, Any]], parsed: list[tuple[str, str, str, Any]], kind: Any
) -> None:
    """Write parsed overrides ``(item, section, key, value)`` into ``data``, checking each key
    against those of the configuration of ``kind``."""
    allowed = kind_config(kind).to_dict() if isinstance(kind, str) and kind in kinds() else None
    sections = [f.name for f in dataclasses.fields(Config)]
    for item, section, key, value in parsed:
        if section not in sections:
            raise ConfigError(
                f"--set {item}: unknown section {section!r}; allowed: {', '.join(sections)}"
            )
        if allowed is not None and key not in allowed[section]:
            what = f" for machine.kind = {kind}" if section in _MACHINE_SHAPED else ""
            raise ConfigError(
                f"--set {item}: unknown key {section}.{key}{what}; allowed: "
                f"{', '.join(allowed[section])}"
            )
        data.setdefault(section, {})[key] = value


#: Sections whose keys depend on the machine.
_MACHINE_SHAPED = ("machine", "workspace", "limits")


def _difference(
    values: Mapping[str, Mapping[str, Any]], defaults: Mapping[str, Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    """The entries of ``values`` that differ from ``defaults`` (``machine.kind`` left out)."""
    out: dict[str, dict[str, Any]] = {}
    for section, items in values.items():
        base = defaults.get(section, {})
        diff = {k: v for k, v in items.items() if k != "kind" and (k not in base or base[k] != v)}
        if diff:
            out[section] = diff
    return out


def _init_fields(cls: type) -> list[dataclasses.Field[Any]]:
    return [f for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")]


def _section_items(name: str, section: Any, machine: Machine) -> dict[str, Any]:
    """One section's configuration keys and plain values."""
    if name == "machine":
        return {
            "kind": machine.kind,
            **{f.name: _plain(getattr(section, f.name)) for f in _init_fields(type(section))},
        }
    if name == "workspace":
        return dict(section.items())
    keys = [f.name for f in _init_fields(type(section))]
    if name == "limits" and not any(machine.angular_axes):
        keys = [k for k in keys if k not in LimitsConfig.ANGULAR_KEYS]
    return {k: _plain(getattr(section, k)) for k in keys}


def _build_named(f: dataclasses.Field[Any], values: Mapping[str, Any], machine: Machine) -> Any:
    """Build the section ``f`` (not the machine) from ``values``, laid out by ``machine``."""
    name = f.name
    if name == "workspace":
        return _build_workspace(values, machine)
    section_cls = _section_class(f)
    if name == "limits":
        allowed = set(_section_items("limits", LimitsConfig(), machine))
        for key in values:
            if key not in allowed:
                raise ConfigError(
                    f"unknown key limits.{key} for machine.kind = {machine.kind}; allowed: "
                    f"{', '.join(sorted(allowed))}"
                )
        for key in ("tau_min", "tau_max"):
            value = values.get(key)
            if isinstance(value, list | tuple) and len(value) != machine.n_act:
                raise ConfigError(
                    f"limits.{key} = {list(value)} is not allowed: expected {machine.n_act} "
                    f"values, one per actuator ({', '.join(machine.actuator_names)})"
                )
        return _build_section(name, section_cls, values)
    return _build_section(name, section_cls, values)


def _build_workspace(values: Mapping[str, Any], machine: Machine) -> WorkspaceConfig:
    names = machine.task_names
    keys = [f"{n}_{b}" for n in names for b in ("min", "max")]
    for key in values:
        if key not in keys:
            raise ConfigError(
                f"unknown key workspace.{key} for machine.kind = {machine.kind}; allowed: "
                f"{', '.join(keys)}"
            )
    default = WorkspaceConfig()
    fallback = default.items() if default.names == names else {}
    bounds: dict[str, float] = {}
    for key in keys:
        if key in values:
            bounds[key] = _coerce(f"workspace.{key}", values[key], float)
        elif key in fallback:
            bounds[key] = fallback[key]
        else:
            raise ConfigError(
                f"workspace.{key} is missing: machine.kind = {machine.kind} has no default box; "
                f"give {', '.join(keys)}"
            )
    return WorkspaceConfig(
        names,
        tuple(bounds[f"{n}_min"] for n in names),
        tuple(bounds[f"{n}_max"] for n in names),
    )


def _section_class(f: dataclasses.Field[Any]) -> type:
    factory = f.default_factory
    if factory is dataclasses.MISSING:  # pragma: no cover - every section has a factory
        raise TypeError(f.name)
    return type(factory())


def _build_section(
    name: str, section_cls: type, values: Mapping[str, Any], kind: str | None = None
) -> Any:
    hints = typing.get_type_hints(section_cls)
    fields = {f.name for f in _init_fields(section_cls)}
    kwargs: dict[str, Any] = {}
    for key, value in values.items():
        if key not in fields:
            what = f" for machine.kind = {kind}" if kind is not None else ""
            raise ConfigError(
                f"unknown key {name}.{key}{what}; allowed: {', '.join(sorted(fields))}"
            )
        kwargs[key] = _coerce(f"{name}.{key}", value, hints[key])
    return section_cls(**kwargs)


def _coerce(where: str, value: Any, hint: Any) -> Any:
    origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{where} = {value!r} is not allowed: expected true or false")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            if not -MAX_INT - 1 <= value <= MAX_INT:
                raise ConfigError(
                    f"{where} = {shown(value)} is not allowed: integers here fit in 64 bits "
                    f"(|value| < 2**63)"
                )
            return value
        raise ConfigError(f"{where} = {shown(value)} is not allowed: expected an integer")
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:
                number = math.inf
            if not math.isfinite(number):
                raise ConfigError(
                    f"{where} = {shown(value)} is not allowed: expected a finite number"
                )
            return number
        raise ConfigError(f"{where} = {shown(value)} is not allowed: expected a number")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where} = {shown(value)} is not allowed: expected a string")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} = {shown(value)} is not allowed: expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{where}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(
                f"{where} = {list(value)!r} is not allowed: expected {len(args)} values"
            )
        return tuple(
            _coerce(f"{where}[{i}]", v, a)
            for i, (v, a) in enumerate(zip(value, args, strict=False))
        )
    if isinstance(hint, types.UnionType):  # pragma: no cover - no such field yet
        raise TypeError(hint)
    return value


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, tuple | list) else value


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")  # pragma: no cover


def _values(obj: Any, names: Iterable[str]) -> Iterable[tuple[str, float]]:
    for name in names:
        yield name, getattr(obj, name)


def _finite(obj: Any, section: str, names: Iterable[str]) -> None:
    for name, value in _values(obj, names):
        if not math.isfinite(value):
            raise ConfigError(
                f"{section}.{name} = {value} is not allowed: expected a finite number"
            )


def _positive(obj: Any, section: str, names: Iterable[str]) -> None:
    _finite(obj, section, names)
    for name, value in _values(obj, names):
        if not value > 0.0:
            raise ConfigError(f"{section}.{name} = {value} is not allowed: it must be > 0")


def _nonnegative(obj: Any, section: str, names: Iterable[str]) -> None:
    _finite(obj, section, names)
    for name, value in _values(obj, names):
        if not value >= 0.0:
            raise ConfigError(f"{section}.{name} = {value} is not allowed: it must be >= 0")


def _seed(obj: Any, section: str) -> None:
    if not 0 <= obj.seed <= MAX_SEED:
        raise ConfigError(
            f"{section}.seed = {obj.seed} is not allowed: seeds are integers in [0, 2**63 - 1]"
        )


def _bytes(n: float) -> str:
    return f"{n / 2**30:.3g} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MiB"


def _finite_pair(obj: Any, section: str, name: str) -> None:
    for i, value in enumerate(getattr(obj, name)):
        if not math.isfinite(value):
            raise ConfigError(
                f"{section}.{name}[{i}] = {value} is not allowed: expected a finite number"
            )


def _choice(obj: Any, section: str, name: str, allowed: tuple[str, ...]) -> None:
    value = getattr(obj, name)
    if value not in allowed:
        raise ConfigError(
            f"{section}.{name} = {shown(value)} is not allowed; allowed: {', '.join(allowed)}"
        )


def _check_machine(config: Config) -> None:
    """The sections laid out by the machine fit it, and it reaches the whole workspace box."""
    machine, ws, lim = config.machine, config.workspace, config.limits
    if ws.names != machine.task_names:
        raise ConfigError(
            f"workspace: the box is over ({', '.join(ws.names)}); machine.kind = "
            f"{machine.kind} has task coordinates ({', '.join(machine.task_names)})"
        )
    for key in ("tau_min", "tau_max"):
        value = getattr(lim, key)
        if len(value) != machine.n_act:
            raise ConfigError(
                f"limits.{key} = {list(value)} is not allowed: expected {machine.n_act} values, "
                f"one per actuator ({', '.join(machine.actuator_names)})"
            )
    margin, worst = machine.box_violation(ws.lower, ws.upper)
    if margin > 0.0:
        return
    pose = ", ".join(f"{n} = {float(x):.4g}" for n, x in zip(ws.names, worst, strict=True))
    box = ", ".join(
        f"{n} in [{lo}, {hi}]" for n, lo, hi in zip(ws.names, ws.lower, ws.upper, strict=True)
    )
    default = type(machine)()
    changed = [
        f"machine.{f.name} = {getattr(machine, f.name)}"
        for f in _init_fields(type(machine))
        if getattr(machine, f.name) != getattr(default, f.name)
    ]
    how = f" with {', '.join(changed)}" if changed else ""
    from pkmpipe.machine.workspace import reach_reason

    # the machine's own words name the limit passed (a leg's stroke, the tilt limit) and the pose
    why = reach_reason(machine, worst)
    where = why or f"in its working mode: reach margin {margin:.4g} at {pose}"
    raise ConfigError(
        f"the workspace box ({box}) is not reachable by machine.kind = {machine.kind}{how}: "
        f"{where}; shrink workspace.* or change machine.*"
    )
