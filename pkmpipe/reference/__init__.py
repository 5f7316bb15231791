"""Independent reference solvers of the optimal control problem (SPEC §4), to check ALD.

Nothing here imports pkmpipe's machine model or its OCP transcription: the machine, the
rollout, the cost and the constraints are written again from SPEC, so that agreement with
ALD means something. :class:`~pkmpipe.reference.ipopt.IpoptPlanner` (CasADi + IPOPT, exact
Hessians) needs the optional ``casadi`` dependency (``pip install pkmpipe[bench]``); it is
imported lazily.

:func:`random_pairs` draws start/goal pairs with the rule of SPEC §6, for the benchmark and the
tests (numpy only).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from pkmpipe.config import WorkspaceConfig

__all__ = ["IpoptPlanner", "IpoptResult", "random_pairs"]

if TYPE_CHECKING:
    from pkmpipe.reference.ipopt import IpoptPlanner, IpoptResult


def random_pairs(
    workspace: WorkspaceConfig,
    n: int,
    seed: int | np.random.Generator,
    min_distance: float = 0.2,
    admissible: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """Start/goal pairs by the rule of SPEC §6, shape ``(n, 2 d)``: the start pose, then the goal
    (``x0, y0, xT, yT`` for a planar box).

    ``2 d`` uniform draws per pair, in that order, inside the workspace box, from
    ``numpy.random.default_rng(seed)``; a pair closer than ``min_distance``, or with an end
    ``admissible`` (poses ``(2, d)`` -> bool ``(2,)``) refuses, is redrawn whole.
    """
    rng = np.random.default_rng(seed)
    d = len(workspace.lower)
    lo = np.array(list(workspace.lower) * 2)
    hi = np.array(list(workspace.upper) * 2)
    out = np.empty((n, 2 * d))
    i = 0
    while i < n:
        pair = rng.uniform(lo, hi)
        ends_ok = admissible is None or bool(np.all(admissible(pair.reshape(2, d))))
        if np.hypot.reduce(pair[d:] - pair[:d]) >= min_distance and ends_ok:
            out[i] = pair
            i += 1
    return out


def __getattr__(name: str) -> Any:
    # Lazy, so that importing the package does not need casadi.
    if name in ("IpoptPlanner", "IpoptResult"):
        from pkmpipe.reference import ipopt

        return getattr(ipopt, name)
    raise AttributeError(name)
