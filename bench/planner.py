"""Planner benchmark: ALD against the independent IPOPT reference on seeded random moves.

``--n`` (default 30) start/goal pairs drawn by the rule of SPEC §6 from the configuration's
``dataset.seed``, each planned

- by IPOPT (:class:`pkmpipe.reference.ipopt.IpoptPlanner`, the NLP built once and reused; its
  one-time build is reported apart);
- by ALD one trajectory at a time (:func:`pkmpipe.ald.solve`), after one untimed warm-up solve;
- by ALD on all pairs at once (:func:`pkmpipe.ald.solve_batch`).

Everything runs on one core (``torch.set_num_threads(1)``, one BLAS thread). Reported per
solver: success rate, median and max solve time per trajectory (wall-clock; CPU time beside
it), throughput (trajectories/s), median iterations, ALD's cost gap to IPOPT (relative, median
and max; negative where ALD found the better local optimum — SPEC §4: the optimum is unique to
about 1e-3) and the max scaled violation. ALD's solutions are also re-evaluated by the reference
transcription, so cost and violation are compared on equal terms.

Run as ``python -m bench.planner [--n N] [--seed S] [--config FILE] [--set k=v] [--no-ald]``;
writes ``bench/results/planner.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from pkmpipe.config import Config, load_config
from pkmpipe.dataset.pairs import admissible_ends
from pkmpipe.reference import random_pairs
from pkmpipe.threads import single_thread_blas

RESULTS = Path(__file__).parent / "results"


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "max": float("nan")}
    return {"median": float(np.median(a)), "max": float(np.max(a))}


def run_ipopt(config: Config, pairs: np.ndarray) -> dict[str, Any]:
    """Plan every pair with one IPOPT planner (built once); per-trajectory records.

    IPOPT starts from its own guess (the minimum-norm straight line), except on a move whose
    straight line crosses a singularity of the machine (:func:`pkmpipe.ocp.detour.crossing`):
    no solver can pull samples back across it, so IPOPT starts there from the initial guess ALD
    starts from (the detour of :mod:`pkmpipe.ocp.detour`), to compare the two on equal terms.
    """
    from pkmpipe.ocp.detour import crossing
    from pkmpipe.ocp.initial import initial_guess
    from pkmpipe.ocp.problem import make_problem
    from pkmpipe.reference.ipopt import IpoptPlanner

    planner = IpoptPlanner(config)
    records = []
    d = config.machine.n_dof
    for p in pairs:
        detour = d == 2 and crossing(config, p[:d], p[d:])
        x0 = initial_guess(make_problem(config, p[:d], p[d:])) if detour else None
        res = planner.solve(p[:d], p[d:], x0=x0)
        records.append(
            {
                "success": res.success,
                "status": res.status,
                "seconds": res.seconds,
                "cpu_seconds": res.cpu_seconds,
                "iterations": res.iterations,
                "cost": res.cost,
                "travel_time": res.travel_time,
                "max_violation": res.max_violation,
                "h_max_active": res.active["h_max"],
                "conditioning_active": res.active["conditioning"] > 0,
                "start": "detour" if detour else "own",
            }
        )
    return {"build_seconds": planner.build_seconds, "records": records, "planner": planner}


def _ald_record(
    result: Any, planner: Any, pair: np.ndarray, ref_cost: float, config: Config
) -> dict[str, Any]:
    from pkmpipe.evaluation.recheck import recheck

    d = config.machine.n_dof
    ev = planner.evaluate(result.trajectory.h, result.trajectory.v, pair[:d], pair[d:])
    rc = recheck(config, pair[:d], pair[d:], result.trajectory.h, result.trajectory.v)
    return {
        "recheck_max_violation": rc.max_violation,
        "conditioning_active": rc.conditioning_active,
        "success": bool(result.success),
        "status": result.status.value,
        "cpu_seconds": float(result.cpu_seconds),
        "n_outer": int(result.n_outer),
        "n_inner": int(result.n_inner),
        "cost": float(result.cost),
        "cost_reference_eval": ev.cost,
        "gap": (ev.cost - ref_cost) / ref_cost,
        "travel_time": float(result.trajectory.travel_time),
        "max_violation": float(result.max_violation),
        "max_violation_reference_eval": ev.max_violation,
    }


def run_ald(
    config: Config, pairs: np.ndarray, ipopt: dict[str, Any], batch: bool
) -> dict[str, Any]:
    """ALD per trajectory (after a warm-up) and, if ``batch``, on all pairs at once."""
    import torch

    from pkmpipe.ald import solve, solve_batch
    from pkmpipe.ocp.problem import make_problem

    torch.set_num_threads(1)
    planner = ipopt["planner"]
    ref = [r["cost"] for r in ipopt["records"]]
    d = config.machine.n_dof
    problems = [make_problem(config, p[:d], p[d:]) for p in pairs]
    solve(problems[0])  # warm-up: first-call costs of torch are not the solver's
    single = []
    for prob, p, c in zip(problems, pairs, ref, strict=True):
        t0, c0 = time.perf_counter(), time.process_time()
        res = solve(prob)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        rec = _ald_record(res, planner, p, c, config)
        rec.update(seconds=wall, process_cpu_seconds=cpu)
        single.append(rec)
    out: dict[str, Any] = {"single": single}
    if batch:
        t0, c0 = time.perf_counter(), time.process_time()
        results = solve_batch(problems)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        out["batch"] = {
            "seconds": wall,
            "cpu_seconds": cpu,
            "records": [
                _ald_record(r, planner, p, c, config)
                for r, p, c in zip(results, pairs, ref, strict=True)
            ],
        }
    return out


def summarize(ipopt: dict[str, Any], ald: dict[str, Any] | None) -> dict[str, dict[str, Any]]:
    """One summary row per solver mode."""
    rows: dict[str, dict[str, Any]] = {}
    recs = ipopt["records"]
    total = sum(r["seconds"] for r in recs)
    rows["IPOPT"] = {
        "success_rate": float(np.mean([r["success"] for r in recs])),
        "seconds": _stats([r["seconds"] for r in recs]),
        "cpu_seconds": _stats([r["cpu_seconds"] for r in recs]),
        "throughput": len(recs) / total,
        "median_iterations": float(np.median([r["iterations"] for r in recs])),
        "iterations": "IPOPT iterations",
        "max_violation": float(max(r["max_violation"] for r in recs)),
        "build_seconds": ipopt["build_seconds"],
        "h_max_binds": float(np.mean([r["h_max_active"] > 0 for r in recs])),
        "conditioning_active_share": float(np.mean([r["conditioning_active"] for r in recs])),
    }
    if ald is None:
        return rows
    modes: list[tuple[str, list[dict[str, Any]], float | None, float | None]] = [
        ("ALD solve", ald["single"], None, None)
    ]
    if "batch" in ald:
        b = ald["batch"]
        modes.append(
            (f"ALD solve_batch ({len(b['records'])})", b["records"], b["seconds"], b["cpu_seconds"])
        )
    for name, rs, batch_wall, batch_cpu in modes:
        gaps = [r["gap"] for r in rs]
        row: dict[str, Any] = {
            "success_rate": float(np.mean([r["success"] for r in rs])),
            "median_iterations": float(np.median([r["n_inner"] for r in rs])),
            "median_outer": float(np.median([r["n_outer"] for r in rs])),
            "iterations": "inner (outer)",
            "gap": {
                **_stats(gaps),
                "min": float(np.min(gaps)),
                "abs_median": float(np.median(np.abs(gaps))),
                "n_better_than_ipopt": int(np.sum(np.asarray(gaps) < -1e-9)),
            },
            "max_violation": float(max(r["max_violation"] for r in rs)),
            "max_violation_reference_eval": float(
                max(r["max_violation_reference_eval"] for r in rs)
            ),
            "recheck_max_violation": float(max(r["recheck_max_violation"] for r in rs)),
            "recheck_share_within_1e-6": float(
                np.mean([r["success"] and r["recheck_max_violation"] <= 1e-6 for r in rs])
            ),
            "conditioning_active_share": float(np.mean([r["conditioning_active"] for r in rs])),
        }
        if batch_wall is None:
            row["seconds"] = _stats([r["seconds"] for r in rs])
            row["cpu_seconds"] = _stats([r["process_cpu_seconds"] for r in rs])
            row["throughput"] = len(rs) / sum(r["seconds"] for r in rs)
        else:
            assert batch_cpu is not None
            # one call for all: the per-trajectory time is the call's share
            row["seconds"] = {
                "median": batch_wall / len(rs),
                "max": batch_wall / len(rs),
                "total": batch_wall,
            }
            row["cpu_seconds"] = {
                "median": batch_cpu / len(rs),
                "max": batch_cpu / len(rs),
                "total": batch_cpu,
            }
            row["throughput"] = len(rs) / batch_wall
        rows[name] = row
    return rows


def render(rows: dict[str, dict[str, Any]], n: int, console: Console) -> None:
    table = Table(title=f"Planner benchmark: {n} random moves (SPEC §6 pairs), one core")
    for col in (
        "solver",
        "success",
        "median s",
        "max s",
        "median CPU s",
        "traj/s",
        "median iter",
        "cost gap med [min, max]",
        "max scaled viol.",
    ):
        table.add_column(col, justify="left" if col == "solver" else "right")
    for name, r in rows.items():
        it = f"{r['median_iterations']:.0f}"
        if "median_outer" in r:
            it += f" ({r['median_outer']:.0f})"
        gap = "–"
        if "gap" in r:
            g = r["gap"]
            gap = f"{g['median']:+.1e} [{g['min']:+.1e}, {g['max']:+.1e}]"
        viol = f"{r['max_violation']:.1e}"
        if "max_violation_reference_eval" in r:
            viol += (
                f" (ref {r['max_violation_reference_eval']:.1e}, recheck "
                f"{r['recheck_max_violation']:.1e})"
            )
        table.add_row(
            name,
            f"{100 * r['success_rate']:.0f}%",
            f"{r['seconds']['median']:.3f}",
            f"{r['seconds']['max']:.3f}",
            f"{r['cpu_seconds']['median']:.3f}",
            f"{r['throughput']:.2f}",
            it,
            gap,
            viol,
        )
    console.print(table)
    ip = rows["IPOPT"]
    active = ", ".join(
        f"{name} {100 * r['conditioning_active_share']:.0f}%" for name, r in rows.items()
    )
    console.print(f"conditioning constraint active on: {active} of the moves")
    console.print(
        f"IPOPT NLP built once in {ip['build_seconds']:.2f} s (not in the times above); "
        f"h_max binds in {100 * ip['h_max_binds']:.0f}% of the moves. ALD iterations: inner "
        "(outer); the batch row divides one solve_batch call among its trajectories. A negative "
        "gap: ALD found a better local optimum than IPOPT."
    )


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Run the benchmark (``argv``: command-line options; none when called from bench.run)."""
    parser = argparse.ArgumentParser(
        prog="python -m bench.planner",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--n", type=int, default=30, help="number of random moves")
    parser.add_argument("--seed", type=int, default=None, help="default: dataset.seed")
    parser.add_argument("--config", type=Path, default=None)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--no-ald", action="store_true", help="IPOPT only")
    parser.add_argument("--no-batch", action="store_true", help="skip ALD's solve_batch")
    parser.add_argument("--out", type=Path, default=RESULTS / "planner.json")
    args = parser.parse_args(list(argv) if argv is not None else [])
    console = Console() if sys.stdout.isatty() else Console(width=160)

    config = load_config(args.config, args.overrides)
    seed = config.dataset.seed if args.seed is None else args.seed
    pairs = random_pairs(
        config.workspace, args.n, seed, config.dataset.min_distance, admissible_ends(config)
    )
    load_before = os.getloadavg()
    with single_thread_blas():
        ipopt = run_ipopt(config, pairs)
        ald = None if args.no_ald else run_ald(config, pairs, ipopt, batch=not args.no_batch)
    rows = summarize(ipopt, ald)
    render(rows, args.n, console)

    out = {
        "n": args.n,
        "seed": seed,
        "config_hash": config.hash(),
        "config": config.to_dict(),
        "host": {
            "node": platform.node(),
            "machine": platform.machine(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
        "pairs": pairs.tolist(),
        "summary": rows,
        "ipopt": {"build_seconds": ipopt["build_seconds"], "records": ipopt["records"]},
        "ald": ald,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2, default=_json_default))
    console.print(f"results: {args.out}")
    return out


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


if __name__ == "__main__":
    main(sys.argv[1:])
