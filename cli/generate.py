"""``pkm generate``: plan the data set of optimal trajectories into ``DIR/dataset``."""

from __future__ import annotations

import contextlib
import enum
import signal
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from cli.common import (
    DEFAULT_RUN_DIR,
    ConfigOption,
    RunDirOption,
    SetOption,
    WaitOption,
    config_from,
    console,
    err_console,
    print_table,
    seed_value,
    user_errors,
)
from pkmpipe.exceptions import ConfigError


class Backend(enum.StrEnum):
    loky = "loky"
    dask = "dask"


@user_errors
def generate_command(
    n_trajectories: Annotated[
        int | None,
        typer.Option(
            "--n-trajectories",
            help="Number of random pairs [default: dataset.n_trajectories].",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(
            "--seed",
            help="Seed of the pairs and the split [default: dataset.seed].",
            show_default=False,
            parser=seed_value,
        ),
    ] = None,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs", "-j", help="Parallel workers [default: all cores].", show_default=False
        ),
    ] = None,
    backend: Annotated[
        Backend, typer.Option("--backend", help="joblib's loky processes, or dask.distributed.")
    ] = Backend.loky,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Address of a dask scheduler (with --backend dask); "
            "default: a local cluster of --jobs workers.",
            show_default=False,
        ),
    ] = None,
    pairs: Annotated[
        Path | None,
        typer.Option(
            "--pairs",
            help="CSV or Parquet file with columns x0, y0, xT, yT: plan exactly these pairs.",
            show_default=False,
        ),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace a data set made from another configuration.")
    ] = False,
    run_dir: RunDirOption = DEFAULT_RUN_DIR,
    config: ConfigOption = None,
    set_: SetOption = None,
    wait: WaitOption = False,
) -> None:
    """Plan time-energy optimal trajectories between start/goal pairs (SPEC §6) into DIR/dataset.

    Resumable: finished chunks are kept; rerun the command to continue an interrupted run.
    """
    from pkmpipe.artifacts import ArtifactWarning
    from pkmpipe.dataset.generate import generate_dataset
    from pkmpipe.dataset.pairs import admissible_ends, read_pairs

    overrides = list(set_ or [])
    if n_trajectories is not None:
        if pairs is not None:
            raise ConfigError(
                "--n-trajectories and --pairs exclude each other: the file sets "
                "the number of trajectories"
            )
        overrides.append(f"dataset.n_trajectories={n_trajectories}")
    if seed is not None:
        overrides.append(f"dataset.seed={seed}")
    cfg = config_from(config, overrides)
    pair_array = (
        None
        if pairs is None
        else read_pairs(
            pairs,
            cfg.workspace,
            cfg.dataset.min_distance,
            cfg.machine.task_units,
            admissible_ends(cfg),
        )
    )

    with _terminate_as_interrupt(), warnings.catch_warnings(), _ProgressBar() as bar:
        warnings.simplefilter("always", ArtifactWarning)
        warnings.showwarning = _show_warning
        report = generate_dataset(
            cfg,
            run_dir,
            pairs=pair_array,
            pairs_source=None if pairs is None else str(pairs),
            jobs=jobs,
            backend=backend.value,
            scheduler=scheduler,
            force=force,
            progress=bar.update,
            wait=wait,
        )
    if report.up_to_date:
        console.print(
            f"{report.directory}: up to date "
            f"({report.summary.get('n_trajectories', '?')} trajectories)",
            soft_wrap=True,
            highlight=False,
        )
        return
    print_table(_summary_table(report))


@contextlib.contextmanager
def _terminate_as_interrupt() -> Iterator[None]:
    """SIGTERM (``kill PID``) stops like Ctrl-C: workers are shut down, finished parts kept."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _show_warning(message: Any, category: Any, *args: Any, **kwargs: Any) -> None:
    from rich.markup import escape

    err_console.print(
        f"[yellow]warning:[/] {escape(str(message))}", highlight=False, soft_wrap=True
    )


class _ProgressBar:
    """A rich progress bar in trajectories, with the rate and ETA of this run's planning
    (trajectories reused from an earlier run count as done, not towards the rate)."""

    def __init__(self) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            ProgressColumn,
            Task,
            TextColumn,
            TimeElapsedColumn,
        )
        from rich.text import Text

        def rate(task: Task) -> float | None:
            planned = task.completed - task.fields["reused"]
            elapsed = task.elapsed
            return planned / elapsed if planned > 0 and elapsed else None

        class Rate(ProgressColumn):
            def render(self, task: Task) -> Text:
                r = rate(task)
                return Text("? traj/s" if r is None else f"{r:.2f} traj/s")

        class Eta(ProgressColumn):
            def render(self, task: Task) -> Text:
                r = rate(task)
                if task.total is None or r is None:
                    return Text("ETA -:--:--")
                left = round((task.total - task.completed) / r)
                return Text(f"ETA {left // 3600}:{left // 60 % 60:02d}:{left % 60:02d}")

        self.progress = Progress(
            TextColumn("planning"),
            BarColumn(),
            MofNCompleteColumn(),
            Rate(),
            TimeElapsedColumn(),
            Eta(),
            console=console,
            transient=False,
        )
        self.task: Any = None

    def __enter__(self) -> _ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.task is not None:
            self.progress.stop()

    def update(self, done: int, total: int) -> None:
        if self.task is None:
            if done >= total:
                return  # nothing to plan: no bar
            self.progress.start()
            self.task = self.progress.add_task("planning", total=total, completed=done, reused=done)
            if done:
                console.print(
                    f"resuming: {done} of {total} trajectories already planned", highlight=False
                )
            return
        self.progress.update(self.task, completed=done)


def _summary_table(report: Any) -> Any:
    from rich.table import Table

    s = report.summary
    table = Table(
        title=f"{report.directory}: {s['n_trajectories']} trajectories, {s['n_samples']} samples",
        show_header=False,
        title_justify="left",
    )
    table.add_column(style="bold")
    table.add_column()
    run = s.get("run", {})
    table.add_row("planned now / reused", f"{run.get('planned', 0)} / {run.get('reused', 0)}")
    if run.get("replanned_parts"):
        table.add_row("replanned parts", ", ".join(run["replanned_parts"]))
    table.add_row("status", ", ".join(f"{k} {v}" for k, v in s["status_counts"].items()))
    sec = s["solve_seconds"]
    table.add_row(
        "solve time per trajectory",
        f"median {sec['median']:.3g} s, max {sec['max']:.3g} s (total {sec['total']:.1f} s)",
    )
    for label, key, unit in (
        ("cost", "cost_range", ""),
        ("travel time", "travel_time_range", " s"),
    ):
        span = s.get(key)
        text = "–" if span is None else f"{span[0]:.4g} … {span[1]:.4g}{unit}"
        table.add_row(f"{label} range", text)
    active = s.get("active_constraints", {})
    table.add_row(
        "active constraints (sum)", ", ".join(f"{k} {v}" for k, v in active.items() if v) or "none"
    )
    if s.get("errors"):
        first = next(iter(s["errors"].items()))
        table.add_row("errors", f"{len(s['errors'])} (trajectory {first[0]}: {first[1]})")
    workers, jobs = run.get("workers", run.get("jobs")), run.get("jobs")
    where = (
        {0: "(nothing to plan)", 1: "in this process"}.get(workers or 0)
        if (run.get("backend") == "loky" and (workers or 0) <= 1)
        else (f"on {workers} {run.get('backend')} worker(s)")
    )
    capped = (
        ""
        if workers is None or jobs is None or workers >= jobs or run.get("scheduler")
        else (f" (--jobs {jobs}: at most one worker per chunk to plan and per core)")
    )
    table.add_row("wall time", f"{run.get('wall_seconds', 0.0):.1f} s {where}{capped}")
    return table
