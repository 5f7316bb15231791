"""The reference moves of a configuration: what ``pkm plan`` plans by default and what the
evaluation report's ALD cases are made of.

For the paper's machine (``machine.kind = "biglide"``) they are the paper's cases (SPEC §4):
start ``(-0.7, -1.1)``, goal ``(0.7, -1.6)``, three passages, the circle of Fig. 13. Any other
machine gets them from its workspace box and its condition number (nothing is tuned per
machine): the EE mass of the mass-sensitivity case is scaled by the paper's 250 / 200; the
reference move is the longest straight chord of the box (inset by
:data:`INSET` of its widths) through the box's high-``kappa`` zone whose ends are well conditioned
(``kappa <= CHORD_END_KAPPA * kappa_max``) and whose straight line peaks at
``CHORD_PEAK * kappa_max`` without leaving the assembly mode: where ``kappa_max`` cuts into the
box the straight line is infeasible and ALD has to route around; a circle about the box centre
where the whole circle is well conditioned; no passage case. A machine with angular task
coordinates (the Stewart platform) turns along its reference move, like the paper's spatial
moves: each angle goes from the inset box's lower face to its upper one.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pkmpipe.config import Config
from pkmpipe.machine.biglide import Biglide

Point = tuple[float, ...]

#: Paper case (Fig. 6-9): start and goal (m) at rest; SPEC §4 reads y0 = -1.1.
PAPER_START: Point = (-0.7, -1.1)
PAPER_GOAL: Point = (0.7, -1.6)
PAPER_PASSAGES: tuple[Point, ...] = ((0.0, -1.4), (0.4, -1.1), (0.5, -1.0))
CIRCLE_CENTER: Point = (0.0, -1.4)
CIRCLE_RADIUS = 0.2
#: Mass-sensitivity case (Fig. 10): the paper's EE mass (kg) beside its model's 200 kg; any
#: other machine's EE mass is scaled by their ratio.
PAPER_M_EE, PAPER_HEAVY_M_EE = 200.0, 250.0

#: Derived cases: fraction of the box widths kept clear of its faces.
INSET = 0.08
#: Derived cases: the ends of the reference move have ``kappa <= CHORD_END_KAPPA kappa_max``.
CHORD_END_KAPPA = 0.6
#: Derived cases: grid points per axis of :func:`kappa_map`.
GRID = 81
#: Derived cases: the reference move's straight line peaks at ``kappa`` in this range (units of
#: ``kappa_max``): infeasible, yet clear of the singularity (below the detour threshold of
#: :mod:`pkmpipe.ocp.detour`), so that ALD itself routes it around the high-``kappa`` zone.
CHORD_PEAK = (1.5, 3.5)
#: Derived cases with angular coordinates: times the reference move's change of orientation
#: (the inset box's full angular range) may be halved to keep its line reachable.
TURN_HALVINGS = 3


@dataclass(frozen=True)
class ReferenceCases:
    """The reference moves of a configuration (poses in the machine's task coordinates).

    ``start``, ``goal``: the reference move, at rest at both ends; ``passages``: the passage
    case's points (empty: none); ``circle``: ``(centre, radius)`` of the circle case (the first
    two task coordinates; ``None``: none); ``source``: where they come from; ``name``: what the
    reference move is called (``paper case`` on the paper's machine); ``paper``: these are the
    paper's cases.
    """

    start: Point
    goal: Point
    passages: tuple[Point, ...]
    circle: tuple[Point, float] | None
    source: str
    name: str = "reference move"
    paper: bool = False

    def mass_beside(self, m_ee: float) -> float:
        """The EE mass (kg) of the mass-sensitivity case beside the configured ``m_ee``: the
        paper's 250 kg (200 kg if ``m_ee`` is 250 already); elsewhere ``m_ee`` times their
        ratio."""
        if self.paper:
            return PAPER_HEAVY_M_EE if m_ee != PAPER_HEAVY_M_EE else PAPER_M_EE
        return m_ee * PAPER_HEAVY_M_EE / PAPER_M_EE

    @property
    def circle_start(self) -> Point | None:
        """Start (and end) of the circle case: the point at angle 0."""
        if self.circle is None:
            return None
        centre, radius = self.circle
        return (centre[0] + radius, *centre[1:])

    def circle_points(self, N: int) -> tuple[tuple[Point, ...], tuple[int, ...]]:
        """Passages on the circle at every interior sample ``k`` at angle ``2 pi k / N``,
        counter-clockwise from :attr:`circle_start` (paper Fig. 13), and their samples."""
        if self.circle is None:
            return (), ()
        (cx, cy, *rest), r = self.circle
        pts = tuple(
            (cx + r * math.cos(2 * math.pi * k / N), cy + r * math.sin(2 * math.pi * k / N), *rest)
            for k in range(1, N)
        )
        return pts, tuple(range(1, N))


def reference_cases(config: Config) -> ReferenceCases:
    """The reference moves of ``config`` (see the module docstring)."""
    if isinstance(config.machine, Biglide):
        return ReferenceCases(
            PAPER_START,
            PAPER_GOAL,
            PAPER_PASSAGES,
            (CIRCLE_CENTER, CIRCLE_RADIUS),
            "the paper's cases (SPEC §4)",
            "paper case",
            paper=True,
        )
    return _derived(config)


def kappa_map(config: Config, n: int = GRID) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The condition number over the box's first two task coordinates (the others at the box
    centre): grid axes ``(n,)`` each and ``kappa`` ``(n, n)`` indexed ``[j, i]`` (``y_j, x_i``);
    infinite where the machine does not reach."""
    ws, machine = config.workspace, config.machine
    lo, hi = np.asarray(ws.lower), np.asarray(ws.upper)
    xs, ys = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    X = np.tile(0.5 * (lo + hi), (n, n, 1))
    X[..., 0], X[..., 1] = xs[None, :], ys[:, None]
    flat = X.reshape(-1, lo.size)
    with np.errstate(all="ignore"):
        reach = np.asarray(machine.reach_margin(flat)) > 0.0
        kappa = np.full(flat.shape[0], np.inf)
        if reach.any():
            kappa[reach] = np.asarray(machine.condition_number(flat[reach]), dtype=float)
    kappa = np.where(np.isfinite(kappa), kappa, np.inf)
    return xs, ys, kappa.reshape(n, n)


@functools.lru_cache(maxsize=8)
def _derived(config: Config) -> ReferenceCases:
    ws, lim, machine = config.workspace, config.limits, config.machine
    lo, hi = np.asarray(ws.lower), np.asarray(ws.upper)
    width = hi - lo
    ilo, ihi = lo + INSET * width, hi - INSET * width
    centre = 0.5 * (lo + hi)
    xs, ys, kappa = kappa_map(config, 41)

    def kappa_of(P: np.ndarray) -> np.ndarray:
        """``kappa`` where reachable and in the assembly mode, else ``inf``."""
        with np.errstate(all="ignore"):
            ok = np.asarray(machine.reach_margin(P)) > 0.0
            out = np.full(P.shape[0], np.inf)
            if ok.any():
                s = np.asarray(machine.inverse_condition_number(P[ok]), dtype=float)
                out[ok] = np.where(s > 0.0, 1.0 / np.where(s > 0.0, s, 1.0), np.inf)
        return out

    # candidate lines through the poses of the high-kappa ring (admissible mode, kappa > max)
    ring = np.argwhere(np.isfinite(kappa) & (kappa > lim.kappa_max))
    through = [np.array([xs[i], ys[j], *centre[2:]]) for j, i in ring[:: max(1, len(ring) // 40)]]
    t = np.linspace(0.0, 1.0, 96)[:, None]
    best: tuple[float, np.ndarray, np.ndarray] | None = None
    for p in through or [centre]:
        for angle in np.deg2rad(np.arange(0.0, 180.0, 15.0)):
            u = np.zeros_like(centre)
            u[0], u[1] = math.cos(angle), math.sin(angle)
            a, b = _chord(p, u, ilo, ihi)
            k = kappa_of(a + t * (b - a))
            ends_ok = max(k[0], k[-1]) <= CHORD_END_KAPPA * lim.kappa_max
            peak = float(k.max())
            if not ends_ok or not np.isfinite(peak):
                continue
            if (
                through
                and not CHORD_PEAK[0] * lim.kappa_max <= peak <= CHORD_PEAK[1] * lim.kappa_max
            ):
                continue
            length = float(np.hypot.reduce((b - a)[:2]))
            if best is None or length > best[0]:
                best = (length, a, b)
    if best is None:  # nothing qualifies: the box diagonal at the centre's other coordinates
        a, b = ilo.copy(), ihi.copy()
        a[2:], b[2:] = centre[2:], centre[2:]
    else:
        _, a, b = best
    a, b = _turn(a, b, ilo, ihi, machine.angular_axes, kappa_of, lim.kappa_max)
    radius = 0.2 * float(min(width[:2]))
    th = np.linspace(0.0, 2.0 * math.pi, 73)
    ring_pts = np.tile(centre, (th.size, 1))
    ring_pts[:, 0] += radius * np.cos(th)
    ring_pts[:, 1] += radius * np.sin(th)
    good = bool(np.all(kappa_of(ring_pts) <= CHORD_END_KAPPA * lim.kappa_max))
    circle = (tuple(float(c) for c in centre), radius) if good else None
    return ReferenceCases(
        tuple(float(c) for c in a),
        tuple(float(c) for c in b),
        (),
        circle,
        "derived from the workspace box and kappa (pkmpipe.ocp.cases)",
    )


def _turn(
    a: np.ndarray,
    b: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    angular: tuple[bool, ...],
    kappa_of: Callable[[np.ndarray], np.ndarray],
    kappa_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The chord ``a → b`` with a change of orientation: every angular coordinate from the
    (inset) box's lower face at ``a`` to its upper face at ``b``, the change halved (at most
    :data:`TURN_HALVINGS` times) until the whole straight line is reachable and its ends are
    well conditioned (``kappa <= CHORD_END_KAPPA kappa_max``); unchanged without angular
    coordinates."""
    ang = np.asarray(angular, dtype=bool)
    if not ang.any():
        return a, b
    t = np.linspace(0.0, 1.0, 96)[:, None]
    mid = 0.5 * (lo + hi)
    for i in range(TURN_HALVINGS + 1):
        scale = 0.5**i
        ta, tb = a.copy(), b.copy()
        ta[ang] = mid[ang] + scale * (lo[ang] - mid[ang])
        tb[ang] = mid[ang] + scale * (hi[ang] - mid[ang])
        k = kappa_of(ta + t * (tb - ta))
        if np.all(np.isfinite(k)) and max(k[0], k[-1]) <= CHORD_END_KAPPA * kappa_max:
            return ta, tb
    return a, b


def _chord(
    p: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The chord of the box ``[lo, hi]`` (first two coordinates) through ``p`` along ``±u``."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(
            u[:2] > 0,
            (hi[:2] - p[:2]) / u[:2],
            np.where(u[:2] < 0, (lo[:2] - p[:2]) / u[:2], np.inf),
        )
        t_lo = np.where(
            u[:2] > 0,
            (lo[:2] - p[:2]) / u[:2],
            np.where(u[:2] < 0, (hi[:2] - p[:2]) / u[:2], -np.inf),
        )
    return p + float(t_lo.max()) * u, p + float(t_hi.min()) * u
