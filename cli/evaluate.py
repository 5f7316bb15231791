"""``pkm evaluate``: the paper's tables and figures, and online planning in closed loop."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

from rich.markup import escape
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    SpinnerColumn,
    TextColumn,
    TimeElapsedColumn,
)
from rich.table import Table

from cli.common import (
    DEFAULT_RUN_DIR,
    ConfigOption,
    RunDirOption,
    SetOption,
    StageProgress,
    WaitOption,
    config_from,
    console,
    force_option,
    print_outcome,
    print_table,
    user_errors,
)
from cli.layout import rich_table
from pkmpipe.formatting import number as _f
from pkmpipe.formatting import unit_text

if TYPE_CHECKING:
    from pkmpipe.evaluation.sections import EvaluationReport
    from pkmpipe.evaluation.tables import TextTable


@user_errors
def evaluate_command(
    run_dir: RunDirOption = DEFAULT_RUN_DIR,
    config: ConfigOption = None,
    set_: SetOption = None,
    force: Annotated[bool, force_option("report")] = False,
    wait: WaitOption = False,
) -> None:
    """Evaluate ALD and NeFuMOP (paper Tables II-IV, Figs. 6-13, closed loop); write DIR/report."""
    from pkmpipe.evaluation.report import REPORT_MD, run_evaluate

    cfg = config_from(config, set_)
    progress = StageProgress(
        SpinnerColumn(),
        TextColumn("evaluate"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.description}"),
        TimeElapsedColumn(),
        transient=True,
        description="checking the upstream stages",
        total=None,
    )

    def on_step(description: str, done: int, total: int) -> None:
        fields: dict[str, Any] = {"completed": done, "total": total}
        if description:
            fields["description"] = description
        progress.update(**fields)

    with progress:
        result = run_evaluate(run_dir, cfg, force=force, progress=on_step, wait=wait)
    r = result.report
    print_outcome(result, timed=True)
    for table, keys in (
        (anchors_table(r), 1),
        (table2(r), 1),
        (cases_table(r), 1),
        (rms_table(r), 2),
        (closed_loop_table(r), 1),
        (speed_table(r), 1),
        *((t, 1) for t in online_tables(r)),
        (robustness_table(r), 2),
    ):
        if table is not None:
            print_table(table, keys)
    for name, reason in skipped_cases(r):
        console.print(f"[dim]{escape(name)} not run: {escape(reason)}[/]")
    console.print(f"report: {result.directory / REPORT_MD}")


def _task_units(r: EvaluationReport) -> str:
    return unit_text(r.machine.task_units)


def _console(title: str, t: TextTable, left: tuple[str, ...] = ()) -> Table:
    """A report section's table (:mod:`pkmpipe.evaluation.tables`) on the console: the columns
    ``left`` left-aligned, the rest right-aligned; a status coloured, a case not run dimmed
    (why it was not run follows the tables, :func:`skipped_cases`)."""

    def cell(column: str, text: str) -> str:
        return _status(text) if column == "status" else escape(text)

    return rich_table(title, t, left, cell)


def anchors_table(r: EvaluationReport) -> Table:
    from pkmpipe.evaluation import tables

    return _console("Paper anchors (SPEC §8) beside ours", tables.anchors_table(r), ("what",))


def table2(r: EvaluationReport) -> Table:
    from pkmpipe.evaluation import tables

    title = f"Table II analogue: the {tables.case_name(r)} with N samples"
    return _console(title, tables.table2(r))


def _status(s: str) -> str:
    from pkmpipe.evaluation.tables import NOT_RUN

    if s.startswith(NOT_RUN):
        return f"[dim]{NOT_RUN}[/]"
    return f"[green]{s}[/]" if s == "converged" else f"[red]{s}[/]"


def cases_table(r: EvaluationReport) -> Table:
    from pkmpipe.evaluation import tables

    return _console("ALD cases (Figs. 6-10, 13)", tables.cases_table(r), ("case", "note"))


def skipped_cases(r: EvaluationReport) -> list[tuple[str, str]]:
    """``(case, reason)`` of the ALD cases the configuration does not admit."""
    from pkmpipe.records import Skipped

    cases = [(f"Table II, N = {row.N}", row.outcome) for row in r.table2] + [
        ("energy only (Fig. 8)", r.time_energy.energy_only),
        ("passages (Fig. 9)", r.passages.outcome),
        ("mass sensitivity (Fig. 10)", r.mass_sensitivity.heavy),
        ("circle (Fig. 13)", r.circle.ald),
    ]
    return [(name, c.skipped) for name, c in cases if isinstance(c, Skipped)]


def rms_table(r: EvaluationReport) -> Table:
    from pkmpipe.evaluation import tables

    return _console(
        "Tables III-IV analogue: NeFuMOP RMS error per split",
        tables.rms_table(r, normalized_outputs=False),
        ("variant", "split"),
    )


def closed_loop_table(r: EvaluationReport) -> Table:
    cl = r.closed_loop
    tu = _task_units(r)
    table = Table(title=f"Online planning in closed loop: {cl.n_pairs} testing pairs")
    for col in (
        "planner",
        f"final error median ({tu})",
        f"final error max ({tu})",
        "travel time (s)",
        "cost ratio vs ALD",
        "worst violation",
        "diverged",
    ):
        table.add_column(col, justify="left" if col == "planner" else "right")
    o = cl.optima
    table.add_row(
        "ALD optimum",
        "imposed",
        "imposed",
        _f(o.travel_time.median),
        "1",
        _f(o.max_violation.max, ".1e"),
        "–",
    )
    for name, v in cl.variants.items():
        table.add_row(
            name,
            _f(v.final_position_error.median, ".2e"),
            _f(v.final_position_error.max, ".2e"),
            _f(v.travel_time.median),
            _f(v.cost_ratio.median),
            _f(v.max_violation.max, ".1e"),
            str(v.n_diverged),
        )
    return table


def robustness_table(r: EvaluationReport) -> Table | None:
    """The plant sweep (SPEC §11): one row per plant and controller; ``None`` if not run."""
    from cli.execute import SUMMARY_COLUMNS, summary_row
    from pkmpipe.execution.robustness import RobustnessResult

    res = r.robustness
    if not isinstance(res, RobustnessResult):
        return None
    table = Table(
        title=f"Robustness: the {res.n_moves} testing moves executed on perturbed "
        "plants (within 0.1 mm and 1 mm/s)"
    )
    for col in ("plant", *SUMMARY_COLUMNS[:-1]):
        table.add_column(col, justify="left" if col == "plant" else "right")
    for row in res.rows:
        for summary in row.summaries.values():
            table.add_row(escape(row.label), *summary_row(summary)[:-1])
    return table


def speed_table(r: EvaluationReport) -> Table:
    from pkmpipe.evaluation import tables

    sp = r.speed
    title = (
        f"Speed: one ALD solve {_f(sp.ald_solve_wall_seconds, '.3g')} s wall "
        f"({_f(sp.ald_solve_cpu_seconds, '.3g')} CPU s; paper 111-122)"
    )
    return _console(title, tables.speed_table(r), ("variant",))


def online_tables(r: EvaluationReport) -> list[Table]:
    """The multi-stage online planner (SPEC §10) on the testing pairs, and its warm start."""
    from pkmpipe.evaluation.online import OnlineEvaluation

    on = r.online
    if on is None:
        return []
    if not isinstance(on, OnlineEvaluation):
        t = Table(title="Multi-stage online planner (SPEC §10)")
        t.add_column("not run")
        t.add_row(on.skipped)
        return [t]
    tu = _task_units(r)
    t = Table(
        title=f"Multi-stage online planner (SPEC §10): {on.n_moves} testing moves, "
        f"proposal {', '.join(on.selected)}"
    )
    for col in (
        "planner",
        "feasible (no ALD)",
        "cost ratio median",
        "p95",
        "max",
        f"final error max ({tu})",
        "one call (ms)",
        "batch (µs/plan)",
        "× batched ALD",
    ):
        t.add_column(col, justify="left" if col == "planner" else "right")
    for p in on.planners:
        cr = p.cost_ratio
        t.add_row(
            p.name,
            f"{100 * p.feasible_share:.1f}%",
            _f(cr["median"], ".5f"),
            _f(cr["p95"], ".5f"),
            _f(cr["max"], ".4f"),
            _f(p.final_position_error["max"], ".1e"),
            _f(1e3 * p.seconds_single, ".3g"),
            _f(1e6 * p.seconds_batch, ".3g"),
            _f(on.ald_seconds_batch / p.seconds_batch, ".3g"),
        )
    out = [t]
    w = on.warm
    if w is not None:
        u = Table(title="ALD warm-started from the learned plans vs cold start (same moves)")
        for col in ("", "cold", "warm", "ratio"):
            u.add_column(col, justify="right")
        u.add_row(
            "inner iterations (median)",
            _f(w.inner_cold),
            _f(w.inner_warm),
            _f(w.inner_ratio, ".3g"),
        )
        u.add_row(
            "wall s, one move alone (median)",
            _f(w.single_cold, ".3g"),
            _f(w.single_warm, ".3g"),
            _f(w.time_ratio, ".3g"),
        )
        u.add_row(
            "wall s, one batch of all",
            _f(w.wall_cold, ".3g"),
            _f(w.wall_warm, ".3g"),
            _f(w.batch_time_ratio, ".3g"),
        )
        u.add_row(
            "cost gap median / max",
            "",
            f"{_f(w.cost_gap_median, '.1e')} / {_f(w.cost_gap_abs_max, '.1e')}",
            "",
        )
        out.append(u)
    return out
