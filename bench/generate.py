"""Data-generation benchmark (issue #3): wall time of `pkm generate` for 200 trajectories with
1 and 2 workers (parallel efficiency), and a larger run for linear growth of time and memory;
the up-to-date rerun (nothing to plan) against the CLI's own start-up (`pkm config`), as a
ratio measured in the same run (issue #14: the timing the unit tests no longer assert).

Each 200-trajectory case runs ``--repeat`` times (default 3) and reports the median wall time
with its range: wall-clock time on a shared virtual machine varies by ±20% from run to run.

Run as ``python -m bench.generate [--large N] [--repeat R]``; results in
``bench/results/generate.json``.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

from rich.console import Console
from rich.table import Table

RESULTS = Path(__file__).parent / "results"


def run_generate(n: int, jobs: int, run_dir: Path, extra: Sequence[str] = ()) -> dict[str, float]:
    """One ``pkm generate`` of ``n`` random moves on ``jobs`` workers into ``run_dir`` (with
    ``extra`` options, e.g. ``--config``), as a subprocess: wall and CPU seconds, peak memory."""
    cmd = [
        sys.executable,
        "-m",
        "cli.main",
        "generate",
        "--n-trajectories",
        str(n),
        "--jobs",
        str(jobs),
        "--run-dir",
        str(run_dir),
        "--force",
        *extra,
    ]
    t0 = time.perf_counter()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "COLUMNS": "120"})
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    wall = time.perf_counter() - t0
    return {
        "n": n,
        "jobs": jobs,
        "wall_s": wall,
        "cpu_s": (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime),
        # ru_maxrss of children is the largest single child (kB on Linux)
        "peak_rss_mb": after.ru_maxrss / 1024.0,
        "trajectories_per_s": n / wall,
    }


def main(argv: list[str] | None = None) -> None:
    args = argv if argv is not None else sys.argv[1:]
    large = int(args[args.index("--large") + 1]) if "--large" in args else 0
    repeat = int(args[args.index("--repeat") + 1]) if "--repeat" in args else 3
    console = Console() if sys.stdout.isatty() else Console(width=120)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = [(200, 1, repeat), (200, 2, repeat)] + ([(large, 2, 1)] if large else [])
        for n, jobs, times in cases:
            console.print(f"generate n={n} jobs={jobs} ({times}×) …")
            runs = [run_generate(n, jobs, Path(tmp) / f"run-{n}-{jobs}") for _ in range(times)]
            walls = sorted(r["wall_s"] for r in runs)
            median = runs[[r["wall_s"] for r in runs].index(walls[len(walls) // 2])]
            rows.append(
                {
                    **median,
                    "runs": len(runs),
                    "wall_min_s": walls[0],
                    "wall_max_s": walls[-1],
                    "wall_all_s": walls,
                }
            )
        rerun = _median_wall(
            [
                sys.executable,
                "-m",
                "cli.main",
                "generate",
                "--n-trajectories",
                "200",
                "--run-dir",
                str(Path(tmp) / "run-200-2"),
            ],
            repeat,
        )
        startup = _median_wall([sys.executable, "-m", "cli.main", "config"], repeat)
    one = next(r for r in rows if r["jobs"] == 1 and r["n"] == 200)
    two = next(r for r in rows if r["jobs"] == 2 and r["n"] == 200)
    table = Table(title=f"pkm generate ({os.cpu_count()} cores)")
    for col in (
        "trajectories",
        "jobs",
        "runs",
        "wall (s), median [min, max]",
        "CPU (s)",
        "traj/s",
        "peak RSS (MB)",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            str(r["n"]),
            str(r["jobs"]),
            str(r["runs"]),
            f"{r['wall_s']:.1f} [{r['wall_min_s']:.1f}, {r['wall_max_s']:.1f}]",
            f"{r['cpu_s']:.1f}",
            f"{r['trajectories_per_s']:.2f}",
            f"{r['peak_rss_mb']:.0f}",
        )
    console.print(table)
    eff = one["wall_s"] / (2 * two["wall_s"])
    met = "met" if two["wall_s"] <= 5.0 else "NOT met"
    console.print(
        f"parallel efficiency on 2 workers: {eff:.0%}; target: 200 trajectories in <= 5 s "
        f"wall on 2 cores: median {two['wall_s']:.1f} s over {two['runs']} runs ({met})"
    )
    console.print(
        f"up-to-date rerun (200 trajectories): median {rerun:.2f} s, "
        f"{rerun / startup:.2f}x the CLI start-up (`pkm config`, {startup:.2f} s)"
    )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "generate.json").write_text(
        json.dumps(
            {
                "runs": rows,
                "parallel_efficiency": eff,
                "up_to_date_rerun_s": rerun,
                "cli_startup_s": startup,
            },
            indent=2,
        )
    )


def _median_wall(cmd: list[str], repeat: int) -> float:
    """Median wall time of ``cmd`` over ``repeat`` runs (it must succeed)."""
    walls = []
    for _ in range(max(repeat, 1)):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        walls.append(time.perf_counter() - t0)
    return sorted(walls)[len(walls) // 2]


if __name__ == "__main__":
    main()
