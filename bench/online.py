"""Online-planning benchmark (issue 10, SPEC §10): the multi-stage planner against its targets.

With the default configuration and data set (200 trajectories, ``dataset.seed``), on
``--fresh`` (default 200) fresh pairs drawn by SPEC §6's rule from another seed (none of them
in the data set): every proposal model, the planner (the model selected on the checking
split), all models together, the issue's crude k-NN floor (20 nearest training moves, periods
scaled by the square root of the length ratio, projected, verified, cheapest feasible kept)
and the paper's step-wise NeFuMOP in closed loop, against the ALD optimum of every fresh move
(:func:`pkmpipe.evaluation.online.evaluate_online`); latency per plan in one call and in a
batch, beside one ALD solve and batched ALD timed in the same run; ALD warm-started from the
learned plans against its cold start. Then every move planned end to end
(``plan(refine=True)``): each returned plan verified or carrying a non-converged status.
Then the learning curve: the same figures for data sets of ``--sizes`` trajectories.

Data sets are planned once into ``--data`` (default ``data/bench-online/n<N>``) and reused (the
generate stage skips an up-to-date data set). Run as ``python -m bench.online [--fresh N]
[--sizes 50,200,1000,5000] [--seed S] [--jobs J]``; writes ``bench/results/online.json``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

RESULTS = Path(__file__).parent / "results"
DEFAULT_SIZES = (50, 200, 1000, 5000)
FRESH_SEED = 7777
#: Moves per call for the throughput figure (the fresh pairs, tiled).
BIG_BATCH = 2000


def _dataset(n: int, data: Path, jobs: int | None, console: Console) -> Path:
    from pkmpipe.config import Config
    from pkmpipe.dataset.generate import generate_dataset

    run_dir = data / f"n{n}"
    cfg = Config().with_overrides([f"dataset.n_trajectories={n}"])
    t0 = time.perf_counter()
    rep = generate_dataset(cfg, run_dir, jobs=jobs)
    console.print(
        f"data set of {n} trajectories in {run_dir}: "
        f"{'reused' if rep.up_to_date else 'planned'} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    return run_dir


def _fresh(n: int, seed: int, known: np.ndarray) -> np.ndarray:
    from pkmpipe.config import Config
    from pkmpipe.dataset.pairs import draw_pairs

    cfg = Config()
    pairs = draw_pairs(n + 10, seed, cfg.workspace, cfg.dataset.min_distance)
    fresh = np.array([p for p in pairs if not np.any(np.all(np.isclose(known, p), axis=1))])
    return fresh[:n]


def _stepwise(run_dir: Path, console: Console) -> dict[str, Any]:
    """The paper's step-wise NeFuMOP, both input variants, trained on ``run_dir``'s data set."""
    from pkmpipe.config import Config
    from pkmpipe.fuzzy.stages import run_cluster, run_train

    out: dict[str, Any] = {}
    for inputs in ("state", "state+goal"):
        sub = run_dir / f"stepwise-{inputs.replace('+', '-')}"
        sub.mkdir(exist_ok=True)
        link = sub / "dataset"
        if not link.exists():
            link.symlink_to((run_dir / "dataset").resolve(), target_is_directory=True)
        cfg = Config().with_overrides([f"train.inputs={inputs}", 'online.models=["knn"]'])
        run_cluster(sub, cfg)
        res = run_train(sub, cfg)
        out[f"NeFuMOP step-wise ({inputs})"] = (
            functools.partial(res.planner.predict, extrapolate="ignore"),
            inputs,
        )
    console.print("step-wise NeFuMOP trained (both input variants)")
    return out


def _end_to_end(planner: Any, fresh: np.ndarray) -> dict[str, Any]:
    """Every fresh move through every stage (refine where verification fails)."""
    from pkmpipe.online.planner import PlanStatus

    t0 = time.perf_counter()
    plans = planner.plan(fresh[:, :2], fresh[:, 2:], refine=True)
    wall = time.perf_counter() - t0
    ok = [p.success for p in plans]
    honest = [p.success or p.status in (PlanStatus.MAX_ITER, PlanStatus.INFEASIBLE) for p in plans]
    verified = [
        p.worst_violation <= 1e-6 and p.final_position_error <= 1e-9 and p.final_speed <= 1e-9
        for p in plans
        if p.success
    ]
    stages: dict[str, int] = {}
    for p in plans:
        stages[f"{p.stage}/{p.status.value}"] = stages.get(f"{p.stage}/{p.status.value}", 0) + 1
    return {
        "n": len(plans),
        "successful": int(sum(ok)),
        "verified_of_successful": int(sum(verified)),
        "honest_status": int(sum(honest)),
        "stages": stages,
        "wall_seconds": wall,
    }


def _throughput(planner: Any, fresh: np.ndarray, repeats: int = 5) -> dict[str, float]:
    """Plans per second of the learned stage on ``BIG_BATCH`` moves in one call."""
    from pkmpipe.evaluation.online import timed

    reps = int(np.ceil(BIG_BATCH / len(fresh)))
    big = np.tile(fresh, (reps, 1))[:BIG_BATCH]
    t = timed(lambda: planner.learned(big[:, :2], big[:, 2:]), repeats)
    return {
        "batch": BIG_BATCH,
        "seconds_per_plan": t / BIG_BATCH,
        "plans_per_second": BIG_BATCH / t,
    }


def _single_call(
    planner: Any, fresh: np.ndarray, n_moves: int = 50, calls: int = 10, repeats: int = 3
) -> dict[str, float]:
    """The learned stage, one move per call: median over ``n_moves`` moves of the seconds per
    call (each the best of ``repeats`` loops of ``calls`` calls), as wall time and as this
    process's CPU time (on a loaded machine the CPU time is what one free core would take),
    with the 1-minute load average of the machine when it ran."""
    wall, cpu = [], []
    for i in range(min(n_moves, len(fresh))):
        s, g = fresh[i, :2], fresh[i, 2:]
        planner.learned(s, g)
        w_i, c_i = [], []
        for _ in range(repeats):
            t0, p0 = time.perf_counter(), time.process_time()
            for _ in range(calls):
                planner.learned(s, g)
            w_i.append((time.perf_counter() - t0) / calls)
            c_i.append((time.process_time() - p0) / calls)
        wall.append(min(w_i))
        cpu.append(min(c_i))
    return {
        "wall_seconds": float(np.median(wall)),
        "cpu_seconds": float(np.median(cpu)),
        "load_average": os.getloadavg()[0],
    }


def _targets(d: dict[str, Any], e2e: dict[str, Any], thr: dict[str, float]) -> list[dict[str, Any]]:
    p = d["planners"][0]
    cr = p["cost_ratio"]
    w = d["warm_start"] or {}
    batched_ald = d["ald_seconds_batch"]
    one = d["single_call"]

    def row(what: str, target: str, value: Any, ok: bool) -> dict[str, Any]:
        return {"target": what, "wanted": target, "measured": value, "met": bool(ok)}

    return [
        row(
            "every plan feasible and at the goal, or a non-converged status",
            "100% of moves",
            f"{e2e['honest_status']} / {e2e['n']} (verified {e2e['verified_of_successful']} of "
            f"{e2e['successful']} successful)",
            e2e["honest_status"] == e2e["n"] and e2e["verified_of_successful"] == e2e["successful"],
        ),
        row(
            "learned stage feasible (no ALD)",
            ">= 98%",
            f"{100 * p['feasible_share']:.1f}%",
            p["feasible_share"] >= 0.98,
        ),
        row(
            "cost ratio to the optimum, median",
            "<= 1.003",
            f"{cr['median']:.5f}",
            cr["median"] <= 1.003,
        ),
        row("cost ratio, p95", "<= 1.01", f"{cr['p95']:.5f}", cr["p95"] <= 1.01),
        row("cost ratio, max", "<= 1.03", f"{cr['max']:.5f}", cr["max"] <= 1.03),
        row(
            "learned stage, one call",
            "<= 0.5 ms per plan",
            f"{1e3 * one['wall_seconds']:.3f} ms wall, {1e3 * one['cpu_seconds']:.3f} ms CPU "
            f"(load average {one['load_average']:.1f}); batched ALD per plan "
            f"{batched_ald / one['wall_seconds']:.0f}x that, one ALD solve "
            f"{d['ald_seconds_single'] / one['wall_seconds']:.0f}x",
            one["wall_seconds"] <= 5e-4,
        ),
        row(
            "learned stage, in a batch",
            ">= 20 000 plans/s",
            f"{thr['plans_per_second']:.0f} plans/s (batch of {thr['batch']}); "
            f"{1 / p['seconds_batch']:.0f} at {d['n_moves']}",
            thr["plans_per_second"] >= 2e4,
        ),
        row(
            "faster per plan than batched ALD (same run)",
            ">= 100x",
            f"{batched_ald * thr['plans_per_second']:.0f}x",
            batched_ald * thr["plans_per_second"] >= 100,
        ),
        row(
            "warm start: fewer inner iterations",
            ">= 3x",
            f"{w.get('inner_ratio', float('nan')):.2f}x ({w.get('inner_cold')} -> "
            f"{w.get('inner_warm')})",
            w.get("inner_ratio", 0) >= 3,
        ),
        row(
            "warm start: less time (one move alone; one batch of all)",
            ">= 2x",
            f"{w.get('time_ratio', float('nan')):.2f}x alone, {w.get('batch_time_ratio', 0):.2f}x "
            f"batched (CPU per move {w.get('cpu_ratio', 0):.2f}x; medians of "
            f"{w.get('repeats', 1)})",
            min(w.get("time_ratio", 0), w.get("batch_time_ratio", 0)) >= 2,
        ),
        row(
            "warm start: same optimum",
            "|cost gap| median <= 1e-6",
            f"{w.get('cost_gap_median', float('nan')):.1e}",
            abs(w.get("cost_gap_median", 1.0)) <= 1e-6,
        ),
    ]


def _planner_table(d: dict[str, Any], title: str) -> Table:
    t = Table(title=title)
    for col in (
        "planner",
        "feasible",
        "ratio median",
        "p95",
        "max",
        "final err max (m)",
        "worst viol. max",
        "one call (ms)",
        "batch (µs/plan)",
        "x one ALD",
        "x batched ALD",
    ):
        t.add_column(col, justify="left" if col == "planner" else "right")
    for p in d["planners"]:
        cr = p["cost_ratio"]
        t.add_row(
            p["name"] + (f" [{p['note']}]" if p["note"] else ""),
            f"{100 * p['feasible_share']:.1f}%",
            f"{cr['median']:.5f}",
            f"{cr['p95']:.5f}",
            f"{cr['max']:.4f}",
            f"{p['final_position_error']['max']:.1e}",
            f"{p['worst_violation']['max']:.1e}",
            f"{1e3 * p['seconds_single']:.3f}",
            f"{1e6 * p['seconds_batch']:.1f}",
            f"{d['ald_seconds_single'] / p['seconds_single']:.0f}",
            f"{d['ald_seconds_batch'] / p['seconds_batch']:.0f}",
        )
    return t


def run(args: argparse.Namespace, console: Console) -> dict[str, Any]:
    from pkmpipe.config import Config
    from pkmpipe.evaluation.online import evaluate_online
    from pkmpipe.online.training import fit_planner, load_moves

    warnings.simplefilter("ignore")
    data = Path(args.data)
    default_n = Config().dataset.n_trajectories
    sizes = sorted(set(args.sizes) | {default_n})
    runs = {n: _dataset(n, data, args.jobs, console) for n in sizes}
    known = np.vstack(
        [
            np.hstack([m.starts, m.goals])
            for m in (load_moves(r, Config().machine) for r in runs.values())
        ]
    )
    fresh = _fresh(args.fresh, args.seed, known)
    console.print(f"{len(fresh)} fresh pairs (seed {args.seed}), none in the data sets")
    out: dict[str, Any] = {"fresh_pairs": len(fresh), "fresh_seed": args.seed, "sizes": {}}
    for n in sizes:
        t0 = time.perf_counter()
        moves = load_moves(runs[n], Config().machine)
        planner = fit_planner(moves, Config())
        fit = time.perf_counter() - t0
        default = n == default_n
        step = _stepwise(runs[n], console) if default else None
        ev = evaluate_online(
            planner,
            fresh[:, :2],
            fresh[:, 2:],
            f"fresh pairs, seed {args.seed}",
            moves.subset("train"),
            step,
            n_single=20,
            repeats=args.repeats,
            warm_repeats=args.warm_repeats,
        )
        d = ev.to_dict()
        d["fit_seconds"] = fit
        d["checking"] = planner.metadata.get("checking")
        console.print(
            _planner_table(
                d,
                f"{n} trajectories ({moves.subset('train').n} training "
                f"moves), {len(fresh)} fresh moves",
            )
        )
        w = d["warm_start"]
        console.print(
            f"warm start: inner {w['inner_cold']} -> {w['inner_warm']} "
            f"({w['inner_ratio']:.2f}x), one move alone {w['single_cold']:.3f} -> "
            f"{w['single_warm']:.3f} s ({w['time_ratio']:.2f}x), CPU per move "
            f"{w['cpu_ratio']:.2f}x, batched wall {w['wall_cold']:.2f} -> "
            f"{w['wall_warm']:.2f} s ({w['batch_time_ratio']:.2f}x), cost gap median "
            f"{w['cost_gap_median']:.1e}, same optimum on "
            f"{100 * w['share_same_optimum']:.0f}%"
        )
        if default:
            e2e = _end_to_end(planner, fresh)
            thr = _throughput(planner, fresh, args.repeats)
            d["single_call"] = _single_call(planner, fresh)
            d["end_to_end"], d["throughput"] = e2e, thr
            d["targets"] = _targets(d, e2e, thr)
            t = Table(
                title=f"Targets (issue 10): default data set ({n} trajectories), "
                f"{len(fresh)} fresh moves"
            )
            for col in ("target", "wanted", "measured", "met"):
                t.add_column(col)
            for r in d["targets"]:
                t.add_row(
                    r["target"],
                    r["wanted"],
                    r["measured"],
                    "[green]yes[/]" if r["met"] else "[red]no[/]",
                )
            console.print(t)
        out["sizes"][str(n)] = d
    curve = Table(title="Learning curve: the planner (selected model) on the fresh moves")
    for col in (
        "trajectories",
        "selected",
        "feasible",
        "ratio median",
        "p95",
        "max",
        "warm inner ratio",
        "warm time ratio alone",
        "batched",
        "fit s",
    ):
        curve.add_column(col, justify="right")
    for n, d in out["sizes"].items():
        p = d["planners"][0]
        w = d["warm_start"]
        curve.add_row(
            n,
            ", ".join(d["selected"]),
            f"{100 * p['feasible_share']:.1f}%",
            f"{p['cost_ratio']['median']:.5f}",
            f"{p['cost_ratio']['p95']:.5f}",
            f"{p['cost_ratio']['max']:.4f}",
            f"{w['inner_ratio']:.2f}",
            f"{w['time_ratio']:.2f}",
            f"{w['batch_time_ratio']:.2f}",
            f"{d['fit_seconds']:.1f}",
        )
    console.print(curve)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.online", description=__doc__)
    parser.add_argument("--fresh", type=int, default=200)
    parser.add_argument("--seed", type=int, default=FRESH_SEED)
    parser.add_argument(
        "--sizes", type=lambda s: [int(x) for x in s.split(",")], default=list(DEFAULT_SIZES)
    )
    parser.add_argument("--data", type=Path, default=Path("data") / "bench-online")
    parser.add_argument("--jobs", type=int, default=None)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument(
        "--warm-repeats",
        type=int,
        default=3,
        help="repeats of the cold and warm ALD solves (times: medians)",
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "online.json")
    args = parser.parse_args(argv if argv is not None else sys.argv[1:])
    console = Console() if sys.stdout.isatty() else Console(width=170)
    from pkmpipe.threads import single_thread_blas, torch_single_thread

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with torch_single_thread(), single_thread_blas():
        results = run(args, console)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from pkmpipe.artifacts import json_ready

    args.out.write_text(json.dumps(json_ready(results), indent=2) + "\n")
    console.print(f"results: {args.out}")


if __name__ == "__main__":
    main()
