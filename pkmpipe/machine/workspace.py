"""The admissible part of a planar machine's workspace box: reachable, in the machine's
assembly mode, and conditioned (``kappa <= kappa_max``), checked on a grid.

Admissible poses are those with ``reach_margin >= 0`` and signed ``1/kappa >= 1/kappa_max``
(:meth:`~pkmpipe.machine.base.Machine.inverse_condition_number`), which excludes both the
high-``kappa`` zone and any pocket of the other assembly mode. A box is usable when it lies in
the reachable region and its admissible part is one connected region: then any two admissible
poses can be joined without a singularity (maybe not in a straight line). Planar machines
(``n_dof == 2``) only: the checks sample the box on a grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pkmpipe.exceptions import ConfigError
from pkmpipe.machine.base import Machine

#: Grid points per axis of :func:`check_workspace` and :func:`admissible_share`.
GRID = 201


def box_grid(
    lower: Sequence[float] | np.ndarray, upper: Sequence[float] | np.ndarray, n: int = GRID
) -> np.ndarray:
    """Poses of an ``n × n`` grid over the box, edges included, ``(n, n, 2)`` (m); axis 0 is
    the second coordinate (``y``), as ``numpy.meshgrid`` lays out an image."""
    xs = np.linspace(lower[0], upper[0], n)
    ys = np.linspace(lower[1], upper[1], n)
    X, Y = np.meshgrid(xs, ys)
    return np.stack([X, Y], axis=-1)


def admissible(machine: Machine, X: np.ndarray, kappa_max: float) -> np.ndarray:
    """Whether poses ``X`` ``(..., 2)`` are reachable, in the machine's assembly mode and
    conditioned, ``kappa <= kappa_max``; bool, ``X.shape[:-1]``."""
    X = np.asarray(X, dtype=float)
    ok = machine.reach_margin(X) >= 0.0
    s = np.full(ok.shape, -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        s[ok] = machine.inverse_condition_number(X[ok])
    return ok & (s >= 1.0 / kappa_max)


def reach_reason(machine: Machine, x: Sequence[float] | np.ndarray) -> str:
    """Why pose ``x`` ``(n,)`` is out of reach, in the words of the machine's inverse kinematics
    (the limit it passes: a leg's stroke, the tilt limit, the arms' reach); ``""`` if it is in
    reach or the machine gives no reason."""
    from pkmpipe.exceptions import KinematicsError

    try:
        with np.errstate(all="ignore"):
            machine.inverse_kinematics(np.asarray(x, dtype=float))
    except KinematicsError as e:
        return str(e)
    return ""


def inadmissible_reason(
    machine: Machine, x: Sequence[float] | np.ndarray, kappa_min: float, kappa_max: float
) -> str | None:
    """Why pose ``x`` ``(n,)`` is not admissible (:func:`admissible`, and ``kappa >=
    kappa_min``), as the end of a sentence about it ("is out of reach …", "lies in the singular
    zone: …"); ``None`` if it is admissible."""
    P = np.asarray([x], dtype=float)
    with np.errstate(all="ignore"):
        margin = float(np.asarray(machine.reach_margin(P))[0])
        if not margin > 0.0:
            why = reach_reason(machine, P[0])
            return (
                f"is out of reach of machine.kind = {machine.kind} in its working mode "
                f"(reach margin {margin:.4g}{'; ' + why if why else ''})"
            )
        kappa = float(np.asarray(machine.condition_number(P))[0])
        signed = float(np.asarray(machine.inverse_condition_number(P))[0])
    if not signed >= 1.0 / kappa_max:
        where = (
            f"kappa = {kappa:.4g} > limits.kappa_max = {kappa_max}"
            if signed > 0.0
            else "the other assembly mode, beyond the type-2 singularity"
        )
        return f"lies in the singular zone: {where}"
    if kappa < kappa_min:
        return f"has kappa = {kappa:.4g}, below limits.kappa_min = {kappa_min}"
    return None


def path_admissible(machine: Machine, P: np.ndarray, kappa_max: float) -> np.ndarray:
    """Whether every pose of paths ``P`` ``(..., k, 2)`` is admissible; bool, ``P.shape[:-2]``."""
    return np.asarray(admissible(machine, P, kappa_max).all(-1))


def straight_paths(pairs: np.ndarray, n: int = 200) -> np.ndarray:
    """Straight lines start → goal of ``pairs`` ``(m, 2 d)`` (the start pose, then the goal:
    ``x0, y0, xT, yT`` for a planar machine), sampled at ``n`` evenly spaced poses,
    ``(m, n, d)``."""
    d = pairs.shape[-1] // 2
    t = np.linspace(0.0, 1.0, n)[None, :, None]
    return pairs[:, None, :d] + t * (pairs[:, None, d:] - pairs[:, None, :d])


def _fields(machine: Machine) -> list[tuple[str, str]]:
    return [(f"workspace.{name}_min", f"workspace.{name}_max") for name in machine.task_names]


def _edge_fields(machine: Machine, x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> str:
    """The box fields whose edges lie nearest pose ``x``, e.g. ``workspace.x_max = 0.9``."""
    names = []
    for i, (lo_name, hi_name) in enumerate(_fields(machine)):
        lo, hi = lower[i], upper[i]
        names.append(f"{lo_name} = {lo:g}" if x[i] - lo < hi - x[i] else f"{hi_name} = {hi:g}")
    return " and ".join(names)


def check_workspace(
    machine: Machine,
    lower: Sequence[float],
    upper: Sequence[float],
    kappa_max: float | None = None,
    n: int = GRID,
) -> None:
    """Raise :class:`ConfigError` (naming the fields) unless the box ``[lower, upper]`` (m) is
    usable by ``machine`` in its working and assembly modes.

    Checked on an ``n × n`` grid, edges included: every pose is reachable
    (``reach_margin >= 0``); with ``kappa_max``, the admissible poses (:func:`admissible`)
    exist and form one connected region (4-neighbour connectivity on the grid), so that no move
    between two of them is infeasible for want of a singularity-free path.
    """
    if machine.n_dof != 2:
        raise ValueError(
            f"check_workspace samples planar boxes; {machine.kind} has n = {machine.n_dof}"
        )
    lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    P = box_grid(lo, hi, n)
    margin = machine.reach_margin(P)
    if not np.all(margin >= 0.0):
        k = np.unravel_index(
            int(np.argmin(np.where(np.isnan(margin), -np.inf, margin))), margin.shape
        )
        x = P[k]
        raise ConfigError(
            f"{_edge_fields(machine, x, lo, hi)}: the box is not reachable by the "
            f"{machine.kind} in its working mode; pose ({x[0]:.4f}, {x[1]:.4f}) m lies "
            f"{-float(margin[k]):.4f} m out of reach"
        )
    if kappa_max is None:
        return
    ok = admissible(machine, P, kappa_max)
    if not ok.any():
        raise ConfigError(
            f"limits.kappa_max = {kappa_max:g} leaves no pose of the workspace box both in the "
            f"{machine.kind}'s assembly mode and conditioned (kappa <= kappa_max)"
        )
    from scipy.ndimage import label

    labels, count = label(ok)
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        largest = np.argsort(sizes)[::-1][:2] + 1
        where = ", ".join(
            f"({P[labels == j][0][0]:.3f}, {P[labels == j][0][1]:.3f})" for j in largest
        )
        raise ConfigError(
            f"limits.kappa_max = {kappa_max:g} and the workspace box: the admissible poses "
            f"(reachable, in the assembly mode, kappa <= kappa_max) form {count} disconnected "
            f"regions (e.g. at {where} m), so moves between them are infeasible"
        )


@dataclass(frozen=True)
class ConditioningShares:
    """How much the conditioning limit cuts into a box, and into straight moves across it.

    Attributes
    ----------
    box_share : float
        Share of the box (grid) that is not admissible (:func:`admissible`).
    endpoint_share : float
        Share of the pairs with a start or goal not admissible.
    crossing_share : float
        Among the pairs with both ends admissible, the share whose straight line is not.
    n_pairs : int
    """

    box_share: float
    endpoint_share: float
    crossing_share: float
    n_pairs: int


def conditioning_shares(
    machine: Machine,
    lower: Sequence[float],
    upper: Sequence[float],
    kappa_max: float,
    pairs: np.ndarray,
    n: int = GRID,
) -> ConditioningShares:
    """Shares of the box and of the moves ``pairs`` ``(m, 4)`` cut by the conditioning limit."""
    box = ~admissible(machine, box_grid(lower, upper, n), kappa_max)
    paths = straight_paths(np.asarray(pairs, dtype=float))
    ok = admissible(machine, paths, kappa_max)
    ends = ok[:, 0] & ok[:, -1]
    crossing = ends & ~ok.all(-1)
    return ConditioningShares(
        box_share=float(box.mean()),
        endpoint_share=float(1.0 - ends.mean()),
        crossing_share=float(crossing.sum() / max(int(ends.sum()), 1)),
        n_pairs=len(paths),
    )
