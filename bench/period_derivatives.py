"""ALD's per-period derivatives (value, gradient, Hessian of the per-period AL block) per machine,
same run: the biglide's closed form (:mod:`pkmpipe.ocp.period_derivatives`), the automatic
differentiation fallback (:mod:`pkmpipe.ocp.period_autodiff`) on the biglide and on the
Gough–Stewart platform, and the platform's own :meth:`~pkmpipe.machine.base.Machine.period_derivatives`
where it has one.

States: ``--n`` random admissible moves per machine (``draw_pairs``, seed 0) of ``--N`` periods at
their initial guesses (``initial_guess``), zero multipliers, penalty 10, travel-time row masked;
torch float64 on one thread. Process CPU time, median of ``--repeat`` runs with the variants timed
in turn within every run; reported per trajectory and as a ratio to the biglide's closed form.

Run as ``python -m bench.period_derivatives [--n 50] [--N 20] [--repeat 5]``; prints a rich table
and writes ``bench/results/period_derivatives.json``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from bench import torch_host
from bench.stewart import _interleaved_medians
from pkmpipe.config import load_config
from pkmpipe.dataset.pairs import admissible_ends, draw_pairs
from pkmpipe.ocp.initial import initial_guess
from pkmpipe.ocp.period_autodiff import period_al_derivatives_autodiff
from pkmpipe.ocp.problem import make_problem
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription, rollout

RESULTS = Path(__file__).parent / "results"
CONFIGS = {"biglide": None, "stewart": "configs/stewart.toml"}


def _arguments(config: str | None, n: int, N: int) -> tuple[Any, ...]:
    """The arguments of a per-period derivative function at the initial guesses of ``n`` moves."""
    cfg = load_config(config, overrides=[f"problem.N={N}"])
    d = cfg.machine.n_dof
    pairs = draw_pairs(n, 0, cfg.workspace, admissible=admissible_ends(cfg))
    problems = [make_problem(cfg, p[:d], p[d:]) for p in pairs]
    tr, data = Transcription.of(problems[0]), BatchData.of(problems)
    h0, v0 = zip(*(initial_guess(p) for p in problems), strict=True)
    h = torch.tensor(np.array(h0), dtype=DTYPE)
    v = torch.tensor(np.array(v0), dtype=DTYPE)
    X, Xd = rollout(tr, h, v, data)
    layout = tr.layout()
    rho = torch.zeros(n, layout.n_ineq, dtype=DTYPE)
    sigma = torch.zeros(n, layout.n_eq, dtype=DTYPE)
    mu = torch.full((n,), 10.0, dtype=DTYPE)
    weights = torch.ones(layout.n_ineq, dtype=DTYPE)
    weights[layout.ineq["travel_time"]] = 0.0
    return (tr, X[:, :-1], Xd[:, :-1], v, h, data, rho, sigma, mu, weights)


def run(n: int, N: int, repeat: int) -> dict[str, Any]:
    torch.set_num_threads(1)
    variants: dict[str, Callable[[], Any]] = {}
    for kind, config in CONFIGS.items():
        args = _arguments(config, n, N)
        variants[f"{kind}, automatic differentiation"] = lambda a=args: (
            period_al_derivatives_autodiff(*a)
        )
        closed = args[0].machine.period_derivatives()
        if closed is not None:
            variants[f"{kind}, closed form"] = lambda f=closed, a=args: f(*a)
    with torch.no_grad():
        seconds = _interleaved_medians(variants, repeat)
    return {
        "n": n,
        "N": N,
        "repeat": repeat,
        "seconds_per_trajectory": {k: s / n for k, s in seconds.items()},
        "machine": torch_host(),
    }


def _table(results: dict[str, Any]) -> Table:
    per = results["seconds_per_trajectory"]
    base = per["biglide, closed form"]
    t = Table(
        title=f"Per-period AL derivatives, {results['n']} trajectories of N = {results['N']} "
        f"at their initial guesses (median of {results['repeat']}, one thread)"
    )
    t.add_column("per-period derivatives")
    t.add_column("per trajectory (ms)", justify="right")
    t.add_column("ratio to the biglide's closed form", justify="right")
    t.add_column("speed-up over the machine's autodiff", justify="right")
    for name, sec in per.items():
        auto = per[name.split(",")[0] + ", automatic differentiation"]
        t.add_row(name, f"{1e3 * sec:.3f}", f"{sec / base:.1f}", f"{auto / sec:.1f}×")
    return t


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.period_derivatives", description=__doc__)
    parser.add_argument("--n", type=int, default=50)
    parser.add_argument("--N", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--out", type=Path, default=RESULTS / "period_derivatives.json")
    args = parser.parse_args(argv)
    results = run(args.n, args.N, args.repeat)
    Console().print(_table(results))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(args.out)


if __name__ == "__main__":
    main()
