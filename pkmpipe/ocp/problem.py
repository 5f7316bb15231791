"""The optimal control problem (SPEC §4): one move between rest states, with optional passages.

A :class:`PlanningProblem` holds everything a solve needs (machine, limits, workspace, cost,
transcription) and is validated on construction; :func:`make_problem` is the friendly builder.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError
from pkmpipe.ocp.cases import (
    CIRCLE_CENTER,
    CIRCLE_RADIUS,
    PAPER_GOAL,
    PAPER_PASSAGES,
    PAPER_START,
    reference_cases,
)

__all__ = [
    "CIRCLE_CENTER",
    "CIRCLE_RADIUS",
    "CIRCLE_START",
    "PAPER_GOAL",
    "PAPER_PASSAGES",
    "PAPER_START",
    "PlanningProblem",
    "arc_length_indices",
    "check_pose",
    "circle_passages",
    "make_problem",
]

Point = tuple[float, ...]

#: Start (and end) of the paper's circle (Fig. 13).
CIRCLE_START: Point = (CIRCLE_CENTER[0] + CIRCLE_RADIUS, CIRCLE_CENTER[1])


@dataclass(frozen=True)
class PlanningProblem:
    """One planning problem.

    Attributes
    ----------
    config : Config
        Machine, limits, workspace, cost and transcription (``problem.N`` periods).
    start, goal : tuple of float, (n,)
        Poses (the machine's task coordinates) at rest at both ends.
    passages : tuple of (n,) tuples
        Imposed passage points, in order.
    passage_indices : tuple of int
        Sample ``k_l`` at which each passage is imposed, strictly increasing in ``1 … N-1``.
    energy_only : bool
        Paper Fig. 8: ``w_t = 0`` and the periods frozen, equal, at ``T_max / N``.
    start_velocity : tuple of float, (n,)
        Task velocity at the start (empty: at rest).
    """

    config: Config
    start: Point
    goal: Point
    passages: tuple[Point, ...] = ()
    passage_indices: tuple[int, ...] = ()
    energy_only: bool = False
    start_velocity: Point = field(default=())

    def __post_init__(self) -> None:
        if not self.start_velocity:  # at rest, in the machine's task dimension
            object.__setattr__(self, "start_velocity", (0.0,) * self.config.machine.n_dof)

    @property
    def N(self) -> int:
        return self.config.problem.N

    @property
    def fixed_period(self) -> float | None:
        """The frozen period (s) of an energy-only problem, else ``None``."""
        return self.config.limits.T_max / self.N if self.energy_only else None

    @property
    def structure(self) -> tuple[object, ...]:
        """Problems with equal structure can be solved together in one batch."""
        return (self.config, len(self.passages), self.passage_indices, self.energy_only)


def arc_length_indices(
    start: Point, passages: Sequence[Point], goal: Point, N: int
) -> tuple[int, ...]:
    """Passage samples ``k_l = round(N s_l / s_total)`` along the polyline, made strictly
    increasing inside ``1 … N-1`` (SPEC §4)."""
    if not passages:
        return ()
    pts = np.array([start, *passages, goal], dtype=float)
    seg = np.hypot.reduce(np.diff(pts, axis=0), axis=-1)
    s = np.cumsum(seg)
    total = float(s[-1])
    P = len(passages)
    if P > N - 1:
        raise ConfigError(f"{P} passages need at least {P + 1} periods; problem.N = {N}")
    raw = [round(N * float(s[l]) / total) if total > 0 else l + 1 for l in range(P)]
    k: list[int] = []
    for l, r in enumerate(raw):
        lo = (k[-1] + 1) if k else 1
        hi = N - 1 - (P - 1 - l)
        k.append(min(max(r, lo), hi))
    return tuple(k)


def circle_passages(N: int) -> tuple[tuple[Point, ...], tuple[int, ...]]:
    """Fig. 13: passages on the circle (centre (0, -1.4) m, radius 0.2 m) at every interior
    sample ``k`` at angle ``2 pi k / N``, counter-clockwise from (0.2, -1.4)."""
    cx, cy = CIRCLE_CENTER
    pts = tuple(
        (
            cx + CIRCLE_RADIUS * math.cos(2 * math.pi * k / N),
            cy + CIRCLE_RADIUS * math.sin(2 * math.pi * k / N),
        )
        for k in range(1, N)
    )
    return pts, tuple(range(1, N))


def make_problem(
    config: Config,
    start: Sequence[float] | None = None,
    goal: Sequence[float] | None = None,
    passages: Sequence[Sequence[float]] = (),
    passage_indices: Sequence[int] | None = None,
    energy_only: bool = False,
) -> PlanningProblem:
    """Validate and build a :class:`PlanningProblem` (arc-length passage indices by default);
    ``start``, ``goal`` default to the configuration's reference move
    (:func:`pkmpipe.ocp.cases.reference_cases`: the paper case on the paper's machine)."""
    if start is None or goal is None:
        ref = reference_cases(config)
        start = ref.start if start is None else start
        goal = ref.goal if goal is None else goal
    N = config.problem.N
    s = check_pose(config, "start", start)
    g = check_pose(config, "goal", goal)
    pts = tuple(check_pose(config, f"passage {i + 1}", p) for i, p in enumerate(passages))
    if passage_indices is None:
        idx = arc_length_indices(s, pts, g, N)
    else:
        idx = tuple(int(k) for k in passage_indices)
        if len(idx) != len(pts):
            raise ConfigError(
                f"passage_indices has {len(idx)} entries for {len(pts)} passages; they must match"
            )
        if any(not 1 <= k <= N - 1 for k in idx) or any(b <= a for a, b in itertools.pairwise(idx)):
            raise ConfigError(
                f"passage_indices = {list(idx)} must be strictly increasing in 1 … {N - 1}"
            )
    if energy_only:
        h = config.limits.T_max / N
        if not config.limits.h_min <= h <= config.limits.h_max:
            raise ConfigError(
                f"energy-only periods T_max / N = {h:.4g} s lie outside "
                f"[limits.h_min, limits.h_max] = [{config.limits.h_min}, {config.limits.h_max}]"
            )
    return PlanningProblem(config, s, g, pts, idx, energy_only)


def check_pose(config: Config, name: str, p: Sequence[float]) -> Point:
    """Pose ``p`` ``(n,)`` as a tuple if a move may start, end or pass there: ``n`` finite task
    coordinates inside the workspace box that the machine reaches in its working mode,
    conditioned within ``[kappa_min, kappa_max]`` in its assembly mode; else a
    :class:`ConfigError` naming it (``name``, e.g. ``start``), the value and what is allowed."""
    from pkmpipe.machine.workspace import inadmissible_reason

    machine, ws, lim = config.machine, config.workspace, config.limits
    n = machine.n_dof
    names = " ".join(t.upper() if len(t) == 1 else t for t in machine.task_names)
    units = ", ".join(sorted(set(machine.task_units)))
    if len(p) != n:
        count = {2: "two", 3: "three", 6: "six"}.get(n, str(n))
        raise ConfigError(f"{name} = {list(p)} must be {count} numbers {names} ({units})")
    X = tuple(float(c) for c in p)
    text = "(" + ", ".join(str(c) for c in X) + ")"
    if not all(math.isfinite(c) for c in X):
        raise ConfigError(f"{name} = {text} must be finite")
    if not ws.contains(X):
        box = ", ".join(
            f"{t} in [{lo}, {hi}]" for t, lo, hi in zip(ws.names, ws.lower, ws.upper, strict=True)
        )
        raise ConfigError(f"{name} = {text} is outside the workspace {box} {units}")
    why = inadmissible_reason(machine, X, lim.kappa_min, lim.kappa_max)
    if why is not None:
        raise ConfigError(f"{name} = {text} {why}")
    return X
