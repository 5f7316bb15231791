"""Data-generation benchmark (issue #3): wall time of `pkm generate` for 200 trajectories with
1 and 2 workers (parallel efficiency), and a larger run for linear growth of time and memory.

Run as ``python -m bench.generate [--large N]``; results in ``bench/results/generate.json``.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

RESULTS = Path(__file__).parent / "results"


def _run(n: int, jobs: int, run_dir: Path) -> dict[str, float]:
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
    console = Console()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n, jobs in [(200, 1), (200, 2)] + ([(large, 2)] if large else []):
            console.print(f"generate n={n} jobs={jobs} …")
            rows.append(_run(n, jobs, Path(tmp) / f"run-{n}-{jobs}"))
    one = next(r for r in rows if r["jobs"] == 1 and r["n"] == 200)
    two = next(r for r in rows if r["jobs"] == 2 and r["n"] == 200)
    table = Table(title=f"pkm generate ({os.cpu_count()} cores)")
    for col in ("trajectories", "jobs", "wall (s)", "CPU (s)", "traj/s", "peak RSS (MB)"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(
            str(r["n"]),
            str(r["jobs"]),
            f"{r['wall_s']:.1f}",
            f"{r['cpu_s']:.1f}",
            f"{r['trajectories_per_s']:.2f}",
            f"{r['peak_rss_mb']:.0f}",
        )
    console.print(table)
    eff = one["wall_s"] / (2 * two["wall_s"])
    console.print(
        f"parallel efficiency on 2 workers: {eff:.0%}; target: 200 trajectories in <= 5 s "
        f"wall on 2 cores (measured {two['wall_s']:.1f} s)"
    )
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "generate.json").write_text(
        json.dumps({"runs": rows, "parallel_efficiency": eff}, indent=2)
    )


if __name__ == "__main__":
    main()
