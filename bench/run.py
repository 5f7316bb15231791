"""``make bench``: every benchmark in turn; each prints rich tables and saves JSON in bench/results/."""

from __future__ import annotations

import importlib
import inspect
import platform
import sys
import time

from rich.console import Console

BENCHMARKS = (
    "bench.planner",
    "bench.generate",
    "bench.fuzzy",
    "bench.stewart",
    "bench.period_derivatives",
    "bench.online",
    "bench.execute",
    "bench.planner:stewart",
    "bench.stewart_pipeline",
)
#: Benchmarks run with options: ``module:label`` -> the module's arguments.
WITH_OPTIONS = {
    # 30 Stewart moves against the IPOPT reference on the same problem
    "bench.planner:stewart": [
        "--config",
        "configs/stewart.toml",
        "--out",
        "bench/results/planner_stewart.json",
    ],
    # 200 Stewart moves against 200 2-DOF ones, the re-check and NeFuMOP against an MLP
    "bench.stewart_pipeline": ["--learn"],
}


def main(argv: list[str] | None = None) -> int:
    names = (argv if argv is not None else sys.argv[1:]) or list(BENCHMARKS)
    console = Console()
    console.print(
        f"[bold]pkmpipe benchmarks[/] on {platform.node()} ({platform.machine()}, "
        f"{platform.processor() or 'cpu'}), Python {platform.python_version()}"
    )
    failed = []
    for name in names:
        console.rule(name)
        t0 = time.perf_counter()
        try:
            bench = importlib.import_module(name.partition(":")[0]).main
            # defaults (or WITH_OPTIONS): this runner's own arguments are benchmark names
            options = WITH_OPTIONS.get(name, [])
            bench(*([options] if inspect.signature(bench).parameters else []))
        except Exception as e:  # a benchmark that breaks must not hide the others
            console.print(f"[red]{name} failed:[/] {type(e).__name__}: {e}")
            failed.append(name)
        console.print(f"{name}: {time.perf_counter() - t0:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
