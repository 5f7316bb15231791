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

Point = tuple[float, float]

#: Paper case (Fig. 6-9): start and goal (m) at rest; SPEC §4 reads y0 = -1.1.
PAPER_START: Point = (-0.7, -1.1)
PAPER_GOAL: Point = (0.7, -1.6)
PAPER_PASSAGES: tuple[Point, ...] = ((0.0, -1.4), (0.4, -1.1), (0.5, -1.0))
CIRCLE_CENTER: Point = (0.0, -1.4)
CIRCLE_RADIUS = 0.2
CIRCLE_START: Point = (CIRCLE_CENTER[0] + CIRCLE_RADIUS, CIRCLE_CENTER[1])


@dataclass(frozen=True)
class PlanningProblem:
    """One planning problem.

    Attributes
    ----------
    config : Config
        Machine, limits, workspace, cost and transcription (``problem.N`` periods).
    start, goal : (float, float)
        EE positions (m) at rest at both ends.
    passages : tuple of (float, float)
        Imposed passage points (m), in order.
    passage_indices : tuple of int
        Sample ``k_l`` at which each passage is imposed, strictly increasing in ``1 … N-1``.
    energy_only : bool
        Paper Fig. 8: ``w_t = 0`` and the periods frozen, equal, at ``T_max / N``.
    """

    config: Config
    start: Point
    goal: Point
    passages: tuple[Point, ...] = ()
    passage_indices: tuple[int, ...] = ()
    energy_only: bool = False
    start_velocity: Point = field(default=(0.0, 0.0))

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
    seg = np.hypot(*np.diff(pts, axis=0).T)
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
    start: Sequence[float] = PAPER_START,
    goal: Sequence[float] = PAPER_GOAL,
    passages: Sequence[Sequence[float]] = (),
    passage_indices: Sequence[int] | None = None,
    energy_only: bool = False,
) -> PlanningProblem:
    """Validate and build a :class:`PlanningProblem` (arc-length passage indices by default)."""
    ws = config.workspace
    N = config.problem.N

    def point(name: str, p: Sequence[float]) -> Point:
        if len(p) != 2:
            raise ConfigError(f"{name} = {list(p)} must be two numbers X Y (m)")
        x, y = float(p[0]), float(p[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ConfigError(f"{name} = ({x}, {y}) must be finite")
        if not ws.contains(x, y):
            raise ConfigError(
                f"{name} = ({x}, {y}) is outside the workspace x in [{ws.x_min}, {ws.x_max}], "
                f"y in [{ws.y_min}, {ws.y_max}] m"
            )
        return (x, y)

    s = point("start", start)
    g = point("goal", goal)
    pts = tuple(point(f"passage {i + 1}", p) for i, p in enumerate(passages))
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
