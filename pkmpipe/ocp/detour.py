"""Detours of the initial guess around the part of a planar box a machine cannot cross.

SPEC §5 starts ALD on the straight line (the polyline through the passages). Where a straight
segment leaves the machine's reach or its assembly mode (signed ``1/kappa <= 0``: it crosses a
type-2 singularity), or passes very close to one (``kappa > DETOUR_KAPPA · kappa_max``), no
smooth descent can bring its samples back: the singularity is a barrier of unbounded forces.
**(choice)** Such a segment is replaced by the shortest path between its ends on a grid of
well-conditioned poses (``kappa <= ROUTE_KAPPA · kappa_max``, 8-neighbour Dijkstra), shortcut
to a few waypoints by line of sight. A segment that only grazes the high-``kappa`` zone
(``kappa_max < kappa <= DETOUR_KAPPA · kappa_max``) stays straight: ALD routes it around the
zone itself (the conditioning constraint becomes active). On a box with no such segment (the
paper's machine) nothing changes.

Planar machines only (``n_dof == 2``); others keep the straight segments.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence

import numpy as np

from pkmpipe.config import Config

#: A segment whose straight line reaches ``kappa > DETOUR_KAPPA kappa_max`` takes a detour.
DETOUR_KAPPA = 4.0
#: Detours run through poses with ``kappa <= ROUTE_KAPPA kappa_max``.
ROUTE_KAPPA = 0.75
#: Grid points per axis of the detour search.
GRID = 121
#: Samples per segment of the straight-line checks.
SAMPLES = 96


def crossing(config: Config, a: np.ndarray, b: np.ndarray, factor: float = DETOUR_KAPPA) -> bool:
    """Whether the segment ``a → b`` (``(2,)`` each) leaves the reach or the assembly mode or
    reaches ``kappa > factor · kappa_max`` somewhere."""
    t = np.linspace(0.0, 1.0, SAMPLES)[:, None]
    return not bool(np.all(_fine(config, a + t * (b - a), factor)))


def route(config: Config, points: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """The polyline through ``points`` (``(k, 2)``: start, passages, goal) with every segment
    that :func:`crossing` flags replaced by a detour; ``(k', 2)``, the given points kept."""
    P = np.asarray(points, dtype=float)
    if config.machine.n_dof != 2 or len(P) < 2:
        return P
    out = [P[0]]
    for a, b in itertools.pairwise(P):
        if crossing(config, a, b):
            out.extend(_detour(config, a, b))
        out.append(b)
    return np.asarray(out)


def _fine(config: Config, X: np.ndarray, factor: float) -> np.ndarray:
    """Reachable, in the assembly mode and ``kappa <= factor · kappa_max``; bool ``X.shape[:-1]``."""
    from pkmpipe.machine.workspace import admissible

    return np.asarray(admissible(config.machine, X, factor * config.limits.kappa_max))


@functools.lru_cache(maxsize=8)
def _graph(config: Config) -> tuple[np.ndarray, object] | None:
    """The routable grid poses ``(m, 2)`` (``kappa <= ROUTE_KAPPA kappa_max``) over the box and
    their 8-neighbour graph (edge weights: distances); ``None`` if no pose is routable."""
    from scipy.sparse import coo_matrix

    from pkmpipe.machine.workspace import box_grid

    ws = config.workspace
    P = box_grid(ws.lower, ws.upper, GRID)
    ok = _fine(config, P, ROUTE_KAPPA)
    if not ok.any():
        return None
    n = ok.shape[0]
    ids = np.full(ok.shape, -1)
    ids[ok] = np.arange(int(ok.sum()))
    flat = P[ok]
    rows, cols, weights = [], [], []
    for dj, di in ((0, 1), (1, 0), (1, 1), (1, -1)):
        lo_i, hi_i = max(0, -di), n - max(0, di)
        src = ids[: n - dj, lo_i:hi_i]
        dst = ids[dj:, lo_i + di : hi_i + di]
        both = (src >= 0) & (dst >= 0)
        s, t = src[both], dst[both]
        w = np.hypot.reduce(flat[t] - flat[s], axis=-1)
        rows += [s, t]
        cols += [t, s]
        weights += [w, w]
    m = flat.shape[0]
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(m, m)
    ).tocsr()
    return flat, graph


def _detour(config: Config, a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Waypoints strictly between ``a`` and ``b`` of the shortest routable path; none if there
    is no such path (the straight segment is kept, and ALD does what it can)."""
    from scipy.sparse.csgraph import dijkstra

    built = _graph(config)
    if built is None:
        return []
    flat, graph = built
    ia = int(np.argmin(np.hypot.reduce(flat - a, axis=-1)))
    ib = int(np.argmin(np.hypot.reduce(flat - b, axis=-1)))
    dist, pred = dijkstra(graph, indices=ia, return_predecessors=True)
    if not np.isfinite(dist[ib]):
        return []
    chain = [ib]
    while chain[-1] != ia:
        chain.append(int(pred[chain[-1]]))
    path = [a, *flat[chain[::-1]], b]
    # line of sight: from each kept point, walk on while the straight line stays routable
    kept = [0]
    while kept[-1] < len(path) - 1:
        i = j = kept[-1]
        while j + 1 < len(path) and (
            j == i or not crossing(config, path[i], path[j + 1], ROUTE_KAPPA / 0.999)
        ):
            j += 1
        kept.append(max(j, i + 1))
    return [np.asarray(path[k]) for k in kept[1:-1]]
