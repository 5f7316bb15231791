"""Gough–Stewart platform data set benchmark (issue 13, SPEC §12), with its same-run baseline.

Measured, in this order, in one run:

- ``pkm generate`` of ``--n`` random moves (default 200) on ``--jobs`` workers (default 2) with
  the default (2-DOF, paper) configuration, then with ``configs/stewart.toml``: wall and CPU
  time of each, and their ratio (target: the Stewart platform within 3× the 2-DOF wall time);
- the Stewart data set: the share ALD reports converged (target ≥ 99%), and every converged
  trajectory re-checked independently (:func:`pkmpipe.evaluation.recheck.recheck_dataset`:
  forces and ``kappa`` recomputed from the samples' periods and accelerations; target: scaled
  violation ≤ 1e-6);
- with ``--learn``: NeFuMOP (the paper's Tsukamoto consequents, the configuration's clustering
  and training) against an MLP of its size given the same inputs (``state+goal``: the 12 state
  coordinates and the goal's 6), RMS on the testing split (normalized by the training split's
  bounds), the models of :mod:`bench.fuzzy`.

``--set k=v`` applies to both configurations (e.g. ``--set problem.N=10`` for a shorter run);
``--keep DIR`` keeps the Stewart run directory (then ``pkm cluster/train/evaluate --run-dir DIR
--config configs/stewart.toml`` finish the pipeline on it).

Run as ``python -m bench.stewart_pipeline [--n N] [--jobs J] [--set k=v] [--keep DIR]
[--learn]``; writes ``bench/results/stewart_pipeline.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from bench.generate import run_generate

RESULTS = Path(__file__).parent / "results"
STEWART_CONFIG = Path(__file__).resolve().parent.parent / "configs" / "stewart.toml"


def _learn(run_dir: Path, overrides: list[str]) -> dict[str, Any]:
    """NeFuMOP against an MLP of its size on the Stewart data set (testing-split RMS), with the
    Stewart configuration's learning settings (``train.inputs = state+goal``); a note instead
    where a split is empty (too few moves)."""
    from bench.fuzzy import _models
    from pkmpipe.config import load_config
    from pkmpipe.fuzzy.stages import SPLITS, load_training_data

    config = load_config(STEWART_CONFIG, overrides)
    data = load_training_data(run_dir, config)
    empty = [s for s in SPLITS if not data.splits[s].n]
    if empty:
        return {"note": f"split(s) {', '.join(empty)} empty: too few moves to compare models"}
    models, _ = _models(data, config, kinds=("tsukamoto",), baselines=("MLP",))
    return models


def run(n: int, jobs: int, overrides: list[str], keep: Path | None, learn: bool) -> dict[str, Any]:
    sets = [a for o in overrides for a in ("--set", o)]
    from pkmpipe.evaluation.recheck import recheck_dataset

    with tempfile.TemporaryDirectory() as tmp:
        base = run_generate(n, jobs, Path(tmp) / "two_dof", sets)
        target = keep if keep is not None else Path(tmp) / "stewart"
        stewart = run_generate(n, jobs, target, ["--config", str(STEWART_CONFIG), *sets])
        chk = recheck_dataset(target)
        print(
            f"generate: 2-DOF {base}, Stewart {stewart}; converged {chk.converged}/{chk.n}, "
            f"re-checked within {chk.tol:g}: {chk.passed} (worst {chk.worst:.1e})",
            flush=True,
        )
        models = _learn(target, overrides) if learn else None
    return {
        "n": n,
        "jobs": jobs,
        "overrides": overrides,
        "two_dof": base,
        "stewart": stewart,
        "wall_ratio": stewart["wall_s"] / base["wall_s"],
        "cpu_ratio": stewart["cpu_s"] / base["cpu_s"],
        "converged": chk.converged,
        "rechecked_within_tol": chk.passed,
        "recheck_tol": chk.tol,
        "recheck_worst": chk.worst,
        "models": models,
    }


def render(r: dict[str, Any], console: Console) -> None:
    t = Table(title=f"pkm generate, {r['n']} moves on {r['jobs']} workers (same run)")
    for col in ("configuration", "wall (s)", "CPU (s)", "wall ratio"):
        t.add_column(col, justify="right")
    t.add_row(
        "2-DOF (default)", f"{r['two_dof']['wall_s']:.1f}", f"{r['two_dof']['cpu_s']:.1f}", "1"
    )
    t.add_row(
        "Stewart",
        f"{r['stewart']['wall_s']:.1f}",
        f"{r['stewart']['cpu_s']:.1f}",
        f"{r['wall_ratio']:.1f}×",
    )
    console.print(t)
    console.print(
        f"Stewart: {r['converged']}/{r['n']} converged ({r['converged'] / r['n']:.0%}; target "
        f">= 99%); re-checked within {r['recheck_tol']:.0e}: {r['rechecked_within_tol']}/"
        f"{r['converged']} (worst {r['recheck_worst']:.1e}); wall-time ratio "
        f"{r['wall_ratio']:.1f} (target <= 3)"
    )
    if r["models"] and "note" in r["models"]:
        console.print(f"models: {r['models']['note']}")
    elif r["models"]:
        m = Table(title="Stewart: learned model vs an MLP of its size (testing split)")
        for col in ("model", "parameters", "RMS (normalized)"):
            m.add_column(col, justify="right")
        for name, entry in r["models"].items():
            if isinstance(entry, dict) and "rms" in entry:
                test = entry["rms"]["test"]
                m.add_row(
                    name,
                    str(entry["n_params"]),
                    "-" if test is None else f"{test['normalized']['all']:.4f}",
                )
        console.print(m)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.stewart_pipeline", description=__doc__)
    parser.add_argument("--n", type=int, default=200)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--keep", type=Path, default=None)
    parser.add_argument("--learn", action="store_true")
    parser.add_argument("--out", type=Path, default=RESULTS / "stewart_pipeline.json")
    args = parser.parse_args(argv if argv is not None else [])
    results = run(args.n, args.jobs, args.overrides, args.keep, args.learn)
    render(results, Console(width=120))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(results, indent=2) + "\n")
    tmp.replace(args.out)


if __name__ == "__main__":
    main(sys.argv[1:])
