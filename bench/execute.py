"""Execution benchmark (issue #11, SPEC §11): re-planning at every sample on imperfect plants.

Data: the data set and model at ``data/`` (``--run-dir``) if they exist, else 200 trajectories
generated, clustered and trained into a temporary folder (``pkm generate``, ``pkm cluster``,
``pkm train``). The online planner is ``DIR/model/proposal`` if the model has one, else fitted
here on the data set (:func:`pkmpipe.online.training.fit_planner`, not saved).

Moves: the converged testing moves of the data set plus ``--fresh`` (100) pairs drawn by the
rule of SPEC §6 with another seed (``--seed``, default 7011), in no split of the data set.
Nominal plans: the online planner's (learned, projected, verified; ALD where verification
fails).

Measured, every controller on the same moves and noise (re-planning, open-loop replay,
step-wise NeFuMOP; the true-plant ALD optimum for the cost ratio):

- the sweep: EE mass 150, 175, 200, 225, 250 kg and friction (``F_v``, ``F_c``) × 0.5 and × 2,
  without noise and with 2% actuator-force noise: final position and speed error, worst
  saturation, share of saturated periods, cost ratio;
- re-planning time per sample, one move at a time on one core (``--timing-moves`` moves on
  the 250 kg plant: every sample's projection and law, as the controller runs it), against
  one ALD solve of the same moves timed in the same run (cold start, one core).

Run as ``python -m bench.execute [--run-dir DIR] [--fresh N] [--seed S]``; prints rich tables
and writes ``bench/results/execute.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

from pkmpipe.artifacts import json_ready
from pkmpipe.config import Config, load_config
from pkmpipe.dataset.pairs import draw_pairs
from pkmpipe.execution.robustness import RobustnessResult, robustness_sweep, sweep_plants
from pkmpipe.execution.run import Nominal, execute_moves
from pkmpipe.fuzzy.planner import OnlinePlanner
from pkmpipe.online.planner import PROPOSAL_DIR, MultiStagePlanner
from pkmpipe.online.training import fit_planner, load_moves
from pkmpipe.threads import single_thread_blas

RESULTS = Path(__file__).parent / "results"
FRESH_SEED = 7011
NOISE = 0.02
TIMING_M_EE = 250.0


def _prepare(run_dir: Path, n_trajectories: int, console: Console) -> tuple[Path, str, Any]:
    """The run directory with a data set and a model (generated into a temporary one if
    ``run_dir`` has none); the temporary folder to clean up, if any."""
    if (run_dir / "dataset" / "manifest.json").is_file() and (run_dir / "model").is_dir():
        return run_dir, f"{run_dir} (existing)", None
    tmp = tempfile.TemporaryDirectory(prefix="pkm-bench-execute-")
    out = Path(tmp.name)
    console.print(
        f"no data set and model at {run_dir}: generating {n_trajectories} "
        f"trajectories, clustering and training into {out} …"
    )
    t0 = time.perf_counter()
    env = {**os.environ, "COLUMNS": "120"}
    for cmd in (["generate", "--n-trajectories", str(n_trajectories)], ["cluster"], ["train"]):
        subprocess.run(
            [sys.executable, "-m", "cli.main", *cmd, "--run-dir", str(out)],
            check=True,
            stdout=subprocess.DEVNULL,
            env=env,
        )
    return (
        out,
        f"{n_trajectories} trajectories made for this run ({time.perf_counter() - t0:.0f} s)",
        tmp,
    )


def _planner(run_dir: Path, config: Config) -> tuple[MultiStagePlanner, str]:
    model = run_dir / "model"
    if (model / PROPOSAL_DIR).is_dir():
        return MultiStagePlanner.load(model, config), f"{model / PROPOSAL_DIR}"
    t0 = time.perf_counter()
    planner = fit_planner(load_moves(run_dir, config.machine), config)
    return planner, f"fitted here on {run_dir}/dataset ({time.perf_counter() - t0:.1f} s)"


def _timing(
    starts: np.ndarray, goals: np.ndarray, config: Config, nominal: Nominal, n: int
) -> dict[str, Any]:
    """Re-planning per sample, one move at a time, and one ALD solve per move (same moves)."""
    import dataclasses

    from pkmpipe.ald import solve
    from pkmpipe.ocp.problem import make_problem

    plant = dataclasses.replace(config.machine, m_ee=TIMING_M_EE)
    per_sample: list[float] = []
    per_move: list[float] = []
    travel: list[float] = []
    for i in range(n):
        one = Nominal(
            nominal.h[i : i + 1],
            nominal.v[i : i + 1],
            nominal.stage[i : i + 1],
            nominal.status[i : i + 1],
            nominal.cost[i : i + 1],
        )
        rep = execute_moves(
            starts[i : i + 1],
            goals[i : i + 1],
            config,
            plant,
            nominal=one,
            controllers=("replan",),
            optimum=False,
        )
        e = rep.executions["replan"]
        per_sample += e.plan_seconds.tolist()
        per_move.append(float(e.plan_seconds.sum()))
        travel.append(float(e.h.sum()))
    solve(make_problem(config, starts[0], goals[0]))  # warm-up, untimed
    ald = []
    for i in range(n):
        t0 = time.perf_counter()
        solve(make_problem(config, starts[i], goals[i]))
        ald.append(time.perf_counter() - t0)
    a = np.asarray(per_sample)
    return {
        "n_moves": n,
        "plant_m_ee": TIMING_M_EE,
        "per_sample": {
            "median": float(np.median(a)),
            "p95": float(np.percentile(a, 95)),
            "max": float(a.max()),
            "n": int(a.size),
        },
        "per_move": {"median": float(np.median(per_move)), "max": float(np.max(per_move))},
        "travel_time_median": float(np.median(travel)),
        "ald_solve": {"median": float(np.median(ald)), "max": float(np.max(ald))},
        "ald_over_replan_sample": float(np.median(ald) / np.median(a)),
        "ald_over_replan_move": float(np.median(ald) / np.median(per_move)),
    }


def run(
    run_dir: Path,
    source: str,
    config: Config,
    fresh: int,
    seed: int,
    timing_moves: int,
    console: Console,
) -> dict[str, Any]:
    """Every measurement; prints the tables, returns the JSON."""
    planner, planner_source = _planner(run_dir, config)
    stepwise = OnlinePlanner.load(run_dir / "model")
    test = load_moves(run_dir, config.machine).subset("test")
    pairs = draw_pairs(fresh, seed, config.workspace, config.dataset.min_distance)
    starts = np.concatenate([test.starts, pairs[:, :2]])
    goals = np.concatenate([test.goals, pairs[:, 2:]])
    console.print(
        f"{test.n} testing moves + {fresh} fresh pairs (seed {seed}); planner: "
        f"{planner_source}; step-wise NeFuMOP: {stepwise.n_inputs} inputs"
    )
    t0 = time.perf_counter()
    nominal = Nominal.of(planner, starts, goals)
    nominal_seconds = time.perf_counter() - t0
    cases = sweep_plants(config.machine, force_noise=(0.0, NOISE))
    t0 = time.perf_counter()
    with single_thread_blas():
        sweep = robustness_sweep(
            starts,
            goals,
            config,
            cases,
            nominal,
            "the online planner's plan (learned; ALD where verification fails)",
            stepwise=stepwise,
            progress=lambda label: console.print(f"  plant: {label}"),
        )
        sweep_seconds = time.perf_counter() - t0
        timing = _timing(starts, goals, config, nominal, min(timing_moves, len(starts)))
    sweep = RobustnessResult(
        sweep.rows,
        sweep.n_moves,
        sweep.kp,
        sweep.kd,
        sweep.nominal_source,
        sweep.stepwise_inputs,
        timing["per_sample"],
    )
    console.print(_sweep_table(sweep))
    console.print(_timing_table(timing))
    console.print(_targets_table(sweep))
    return {
        "source": source,
        "planner": planner_source,
        "fresh_seed": seed,
        "n_testing_moves": test.n,
        "n_fresh": fresh,
        "nominal": {
            "stages": {s: nominal.stage.count(s) for s in set(nominal.stage)},
            "statuses": {s: nominal.status.count(s) for s in set(nominal.status)},
            "seconds": nominal_seconds,
        },
        "sweep": sweep.to_dict(),
        "sweep_seconds": sweep_seconds,
        "timing": timing,
        "targets": sweep.targets(),
        "config": config.to_dict(),
        "host": {
            "node": platform.node(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "load_average": os.getloadavg(),
        },
    }


def _e(x: float) -> str:
    return "–" if x is None or x != x else f"{x:.1e}"


def _sweep_table(sweep: RobustnessResult) -> Table:
    table = Table(title=f"Execution on perturbed plants ({sweep.n_moves} moves)")
    for col in (
        "plant",
        "controller",
        "within",
        "error med",
        "error max (m)",
        "speed max (m/s)",
        "worst force/limit",
        "sat.",
        "cost ratio med / max",
    ):
        table.add_column(col, justify="right")
    for r in sweep.rows:
        for name, s in r.summaries.items():
            table.add_row(
                r.label,
                name,
                f"{s.n_within}/{s.n_moves}" + (f" ({s.n_diverged} div.)" if s.n_diverged else ""),
                _e(s.final_position_error["median"]),
                _e(s.final_position_error["max"]),
                _e(s.final_speed["max"]),
                f"{s.worst_saturation['max']:.3f}",
                f"{100 * s.saturated_share:.2f}%",
                f"{s.cost_ratio['median']:.4f} / {s.cost_ratio['max']:.4f}",
            )
    return table


def _timing_table(t: dict[str, Any]) -> Table:
    table = Table(
        title=f"Re-planning time, one move at a time ({t['n_moves']} moves, "
        f"m_ee = {t['plant_m_ee']:g} kg plant), against ALD in the same run"
    )
    table.add_column("what")
    table.add_column("median", justify="right")
    table.add_column("max", justify="right")
    ps, pm, ald = t["per_sample"], t["per_move"], t["ald_solve"]
    table.add_row("re-plan, per sample (ms)", f"{ps['median'] * 1e3:.3f}", f"{ps['max'] * 1e3:.3f}")
    table.add_row("re-plan, per move (ms)", f"{pm['median'] * 1e3:.2f}", f"{pm['max'] * 1e3:.2f}")
    table.add_row("travel time per move (s)", f"{t['travel_time_median']:.2f}", "")
    table.add_row("one ALD solve (ms)", f"{ald['median'] * 1e3:.0f}", f"{ald['max'] * 1e3:.0f}")
    table.add_row("ALD solve / re-plan sample", f"{t['ald_over_replan_sample']:.0f}x", "")
    table.add_row("ALD solve / re-planned move", f"{t['ald_over_replan_move']:.0f}x", "")
    return table


def _targets_table(sweep: RobustnessResult) -> Table:
    table = Table(title="Targets (issue #11) of the re-planning controller")
    for col in ("target", "measured", "met"):
        table.add_column(col)
    for t in sweep.targets():
        met = "–" if t["met"] is None else ("[green]yes[/]" if t["met"] else "[red]no[/]")
        table.add_row(t["target"], t["measured"], met)
    return table


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m bench.execute",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--run-dir", type=Path, default=Path("data"))
    parser.add_argument("--n-trajectories", type=int, default=200)
    parser.add_argument("--fresh", type=int, default=100)
    parser.add_argument("--seed", type=int, default=FRESH_SEED)
    parser.add_argument("--timing-moves", type=int, default=40)
    parser.add_argument("--config", type=Path, default=None)
    parser.add_argument("--set", dest="overrides", action="append", default=[])
    parser.add_argument("--out", type=Path, default=RESULTS / "execute.json")
    args = parser.parse_args(list(argv) if argv is not None else [])
    console = Console() if sys.stdout.isatty() else Console(width=160)
    config = load_config(args.config, args.overrides)
    run_dir, source, tmp = _prepare(args.run_dir, args.n_trajectories, console)
    try:
        results = run(run_dir, source, config, args.fresh, args.seed, args.timing_moves, console)
    finally:
        if tmp is not None:
            tmp.cleanup()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(json_ready(results), indent=2) + "\n")
    console.print(f"wrote {args.out}")


if __name__ == "__main__":
    main(sys.argv[1:])
