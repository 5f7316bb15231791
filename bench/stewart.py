"""Gough–Stewart platform model speed (SPEC §12): the closed-form inverse dynamics against the
generic composition of :class:`pkmpipe.machine.base.Machine` (``J^{-T}(M Ẍ + c + G) + tau_f``),
same run, same states.

States: ``--batch`` (default 100 × 40) random poses in the default workspace box with random
velocities and accelerations, torch float64 on one thread (and numpy). Measured, median of
``--repeat`` runs (process CPU time, the two timed in turn in every run): the forces alone; forces + gradient of ``Σ tau²`` (one backward); forces +
a Hessian-vector product of ``Σ tau²`` (double backward, what a second-order optimizer asks).

Run as ``python -m bench.stewart [--repeat R]``; prints a rich table and writes
``bench/results/stewart.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from bench import torch_host
from pkmpipe.machine.base import Machine
from pkmpipe.machine.stewart import STEWART_DEFAULTS, Stewart

RESULTS = Path(__file__).parent / "results"


def _interleaved_medians(fns: dict[str, Callable[[], Any]], repeat: int) -> dict[str, float]:
    """Median CPU seconds of each function, the functions timed in turn within every repeat (so
    that load from other processes falls on all of them alike)."""
    for fn in fns.values():
        fn()  # warm-up
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeat):
        for name, fn in fns.items():
            t0 = time.process_time()
            fn()
            times[name].append(time.process_time() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def run(batch: tuple[int, ...], repeat: int, seed: int = 0) -> dict[str, Any]:
    torch.set_num_threads(1)
    m = Stewart()
    rng = np.random.default_rng(seed)
    lo = np.array(STEWART_DEFAULTS["workspace"]["lower"])
    hi = np.array(STEWART_DEFAULTS["workspace"]["upper"])
    X = rng.uniform(lo, hi, (*batch, 6))
    Xd = rng.normal(0.0, 0.2, X.shape)
    Xdd = rng.normal(0.0, 2.0, X.shape)
    variants: dict[str, Callable[..., Any]] = {
        "closed form": m.inverse_dynamics,
        "generic composition": lambda *a: Machine.inverse_dynamics(m, *a),
    }
    T = [torch.tensor(a, dtype=torch.float64) for a in (X, Xd, Xdd)]

    def numpy_(f: Callable[..., Any]) -> Any:
        return f(X, Xd, Xdd)

    def forward(f: Callable[..., Any]) -> Any:
        return f(*T)

    def gradient(f: Callable[..., Any]) -> Any:
        Y = [t.clone().requires_grad_(True) for t in T]
        return torch.autograd.grad(f(*Y).square().sum(), Y)

    def hvp(f: Callable[..., Any]) -> Any:
        Y = [t.clone().requires_grad_(True) for t in T]
        g = torch.autograd.grad(f(*Y).square().sum(), Y, create_graph=True)
        return torch.autograd.grad(sum((gi * ti).sum() for gi, ti in zip(g, T, strict=True)), Y)

    rows: dict[str, dict[str, float]] = {name: {} for name in variants}
    for what, how in (
        ("numpy", numpy_),
        ("torch forward", forward),
        ("torch gradient", gradient),
        ("torch Hessian-vector", hvp),
    ):
        med = _interleaved_medians(
            {name: (lambda f=f, how=how: how(f)) for name, f in variants.items()}, repeat
        )
        for name, sec in med.items():
            rows[name][what] = sec
    agree = float(
        np.abs(
            variants["closed form"](X, Xd, Xdd) - variants["generic composition"](X, Xd, Xdd)
        ).max()
    )
    return {
        "batch": list(batch),
        "repeat": repeat,
        "seconds": rows,
        "max_abs_difference_N": agree,
        "machine": torch_host(),
    }


def _table(results: dict[str, Any]) -> Table:
    rows = results["seconds"]
    base = rows["generic composition"]
    t = Table(
        title=f"Stewart inverse dynamics, {' × '.join(map(str, results['batch']))} states "
        f"(median of {results['repeat']}; max |difference| {results['max_abs_difference_N']:.1e} N)"
    )
    t.add_column("what")
    for name in rows:
        t.add_column(f"{name} (ms)", justify="right")
    t.add_column("speed-up", justify="right")
    for what in base:
        t.add_row(
            what,
            *(f"{1e3 * rows[n][what]:.2f}" for n in rows),
            f"{base[what] / rows['closed form'][what]:.2f}×",
        )
    return t


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.stewart", description=__doc__)
    parser.add_argument("--batch", type=int, nargs="+", default=[100, 40])
    parser.add_argument("--repeat", type=int, default=21)
    parser.add_argument("--out", type=Path, default=RESULTS / "stewart.json")
    args = parser.parse_args(argv)
    results = run(tuple(args.batch), args.repeat)
    Console().print(_table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(args.out)


if __name__ == "__main__":
    main()
