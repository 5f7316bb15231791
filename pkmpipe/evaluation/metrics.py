"""The paper's figures, and the measures of the evaluation report that are pure functions of
arrays: relative speed, the left-point electric energy, perturbed inputs, a call's seconds.
The report's typed sections are in :mod:`pkmpipe.evaluation.sections`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: The paper's figures the report sets beside ours (SPEC §8).
PAPER: dict[str, Any] = {
    "ald_cpu_seconds": [111.0, 122.0],
    "ald_inner_per_outer": [4, 5],
    "ald_outer": [7, 10],
    "ald_precision": [1e-4, 1e-3],
    "passage_precision": 7e-4,
    "passage_primal_dual": [7, 9],
    "time_energy_percent_faster": 21.0,
    "time_energy_percent_faster_ipopt": 16.8,
    "training_seconds": 283.0,
    "training_epochs": 40,
    "training_rows": 4000,
    "rms_train": 0.0154,
    "rms_test": 0.0019,
    "rms_test_perturbed": 0.0024,
    "rms_check_perturbed": 0.0026,
}

# --- ALD results ---------------------------------------------------------------------------------


def percent_faster(t_fast: float, t_slow: float) -> float:
    """How much shorter ``t_fast`` is than ``t_slow``, in % of ``t_slow``."""
    return 100.0 * (t_slow - t_fast) / t_slow if t_slow > 0 else math.nan


def electric_energy_left(tau: np.ndarray, h: np.ndarray, tau_max: Sequence[float]) -> float:
    """Normalized electric energy ``Σ_k h_k Σ_i (tau_k,i / tau_max,i)²`` (s), left-point rule.

    Used where only the force at the start of each period is known (a learned planner's
    output), for the ALD side as well, so both are measured alike.
    """
    e = ((np.asarray(tau) / np.asarray(tau_max)) ** 2).sum(-1)
    return float(np.sum(np.asarray(h) * e))


# --- learned planner -----------------------------------------------------------------------------


def perturbed_inputs(
    X: np.ndarray, input_bounds: np.ndarray, fraction: float, seed: int, key: Sequence[int]
) -> np.ndarray:
    """``X`` (n, d) perturbed by ``fraction`` of each input's training range.

    ``X + fraction (max - min) u`` with ``u`` uniform in [-1, 1], drawn from
    ``SeedSequence(seed, spawn_key=key)`` (one stream per variant and split, so the draws do
    not depend on what else is evaluated). **(choice)** The paper's "perturbed by 5%" is read
    as 5% of each input's range, i.e. ±0.05 in normalized units: a relative perturbation
    ``x (1 + 5% u)`` would leave the rest states (``xd = yd = 0``) untouched.
    """
    A = np.asarray(X, dtype=np.float64)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=tuple(key)))
    span = input_bounds[1] - input_bounds[0]
    return np.asarray(A + fraction * span * rng.uniform(-1.0, 1.0, size=A.shape))


def time_call(fn: Callable[[], object], min_seconds: float = 0.2, repeats: int = 5) -> float:
    """Seconds per call of ``fn``: the best of ``repeats`` timed loops of at least
    ``min_seconds`` each (timeit's rule: the minimum is the least disturbed)."""
    fn()
    n = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        dt = time.perf_counter() - t0
        if dt >= min_seconds / repeats or n >= 1 << 20:
            break
        n *= 2
    best = dt / n
    for _ in range(repeats - 1):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best
