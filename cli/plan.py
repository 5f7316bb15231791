"""``pkm plan``: plan one optimal trajectory with ALD and show how it was found; or, with
``--model`` and/or ``--pairs``, plan moves with the multi-stage online planner (SPEC §10)."""

from __future__ import annotations

import contextlib
import json
import warnings
from pathlib import Path
from typing import Annotated

import typer

from cli.common import (
    ConfigOption,
    SetOption,
    config_from,
    console,
    fail,
    model_folder,
    output_file,
    parse_pose,
    pose_option,
    print_table,
    print_written,
    user_errors,
    user_moves,
)
from cli.render import history_table, move_table, moves_table, summary_table
from pkmpipe.config import Config
from pkmpipe.exceptions import ConvergenceWarning
from pkmpipe.ocp.cases import reference_cases
from pkmpipe.ocp.problem import make_problem
from pkmpipe.result import PlanResult, Status

Point = tuple[float, ...]


@user_errors
def plan_command(
    start: Annotated[
        str | None,
        pose_option(
            "Start X Y (the machine's task coordinates, e.g. m; six numbers "
            "x y z phi theta psi on the Stewart platform), at rest; default: the "
            "reference move (the paper case on the paper's machine)."
        ),
    ] = None,
    goal: Annotated[
        str | None,
        pose_option("Goal X Y (the task coordinates), at rest; default: the reference move."),
    ] = None,
    passage: Annotated[
        list[str] | None,
        pose_option(
            'Imposed passage X Y (the task coordinates), repeatable, in order (also "X Y").'
        ),
    ] = None,
    energy_only: Annotated[
        bool, typer.Option(help="Fig. 8 case: w_t = 0, periods frozen at T_max / N.")
    ] = False,
    circle: Annotated[
        bool,
        typer.Option(
            help="Fig. 13 case: the circle of radius 0.2 m about (0, -1.4) on "
            "the paper's machine (the reference circle on another)."
        ),
    ] = False,
    model: Annotated[
        Path | None,
        typer.Option(
            "--model",
            help="Plan with the multi-stage online planner trained in this "
            "folder (DIR/model, or a run directory).",
            show_default=False,
        ),
    ] = None,
    pairs: Annotated[
        Path | None,
        typer.Option(
            "--pairs",
            help="CSV or Parquet with columns x0, y0, xT, yT: plan every "
            "row (with --model: online; without: ALD).",
            show_default=False,
        ),
    ] = None,
    no_refine: Annotated[
        bool, typer.Option("--no-refine", help="With --model: the learned stage alone (no ALD).")
    ] = False,
    refine_all: Annotated[
        bool,
        typer.Option(
            "--refine-all",
            help="With --model: refine every move with ALD "
            "from its learned plan (default: only where verification fails).",
        ),
    ] = False,
    out: Annotated[Path | None, typer.Option(help="Write the samples as Parquet.")] = None,
    plot: Annotated[Path | None, typer.Option(help="Write the Fig. 6-7 panels as PNG.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary only.")] = False,
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Plan one time-energy optimal trajectory (default: the paper case of Fig. 6-9)."""
    cfg = config_from(config, set_)
    out = output_file(out, "--out", (".parquet",))
    plot = output_file(plot, "--plot", (".png",))
    d = cfg.machine.n_dof
    start_p = None if start is None else parse_pose("--start", start, d)
    goal_p = None if goal is None else parse_pose("--goal", goal, d)
    if model is not None or pairs is not None:
        if passage or energy_only or circle:
            raise fail(
                "--model and --pairs plan moves from rest to rest: drop --passage, "
                "--energy-only and --circle"
            )
        if no_refine and refine_all:
            raise fail("--no-refine and --refine-all contradict each other: give one")
        if pairs is not None and (start is not None or goal is not None):
            raise fail("give either --pairs FILE or --start/--goal, not both")
        model = None if model is None else model_folder(model)
        explicit = config is not None or bool(set_)
        _plan_moves(
            cfg, explicit, start_p, goal_p, model, pairs, no_refine, refine_all, out, plot, as_json
        )
        return
    if no_refine or refine_all:
        raise fail("--no-refine and --refine-all need --model")
    points = [parse_pose("--passage", p, d) for p in passage or []]
    s: Point | None = start_p
    g: Point | None = goal_p
    indices = None
    if circle:
        if points:
            raise fail("--circle sets its own passages; drop --passage")
        ref = reference_cases(cfg)
        if ref.circle_start is None:
            raise fail(
                f"--circle: machine.kind = {cfg.machine.kind} has no well-conditioned "
                "circle in its workspace box"
            )
        points_t, idx = ref.circle_points(cfg.problem.N)
        points, indices = list(points_t), list(idx)
        s = g = ref.circle_start
    problem = make_problem(cfg, s, g, points, indices, energy_only)
    from pkmpipe.ald import solve

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        # no spinner when stdout is the JSON summary
        with contextlib.nullcontext() if as_json else console.status("planning with ALD…"):
            result = solve(problem)
    if out is not None:
        _write_samples(out, result, cfg)
    if plot is not None:
        _write_plot(plot, result, cfg)
    if as_json:
        typer.echo(json.dumps(result.summary(), indent=2))
    else:
        print_table(history_table(result))
        print_table(summary_table(result))
        print_written(out, plot)
    if result.status is not Status.CONVERGED:
        bad = [k for k, v in result.violations.items() if v > 1e-6]
        what = f"; violated: {', '.join(bad)}" if bad else ""
        raise fail(f"plan {result.status.value}: {result.message}{what}")


def _plan_moves(
    cfg: Config,
    explicit: bool,
    start: Point | None,
    goal: Point | None,
    model: Path | None,
    pairs: Path | None,
    no_refine: bool,
    refine_all: bool,
    out: Path | None,
    plot: Path | None,
    as_json: bool,
) -> None:
    """``--model`` / ``--pairs``: many moves (or one) with the online planner or ALD."""
    from pkmpipe.online.planner import MultiStagePlanner, ald_move

    planner = None
    if model is not None:
        planner = MultiStagePlanner.load(model, cfg if explicit else None)
        cfg = planner.config
    d = cfg.machine.n_dof
    P = user_moves(cfg, pairs, start, goal, distinct=planner is not None)
    with (
        contextlib.nullcontext()
        if as_json
        else console.status(
            f"planning {P.shape[0]} move(s) " + ("online" if planner else "with ALD") + "…"
        )
    ):
        if planner is not None:
            plans = planner.plan(
                P[:, :d], P[:, d:], refine="always" if refine_all else not no_refine
            )
        else:
            from pkmpipe.ald import solve_batch

            problems = [make_problem(cfg, p[:d], p[d:]) for p in P]
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ConvergenceWarning)
                plans = [ald_move(r, p[d:]) for r, p in zip(solve_batch(problems), P, strict=True)]
    if out is not None:
        _write_moves(out, plans, cfg, pairs)
    if plot is not None:
        _write_move_plot(plot, plans, cfg)
    if as_json:
        doc = plans[0].summary() if pairs is None else [p.summary() for p in plans]
        typer.echo(json.dumps(doc, indent=2))
    else:
        print_table(
            move_table(plans[0], cfg.machine.task_units)
            if len(plans) == 1
            else moves_table(plans, cfg.machine.task_units)
        )
        print_written(out, plot)
    bad = [i for i, p in enumerate(plans) if not p.success]
    if bad:
        p = plans[bad[0]]
        what = f"move {bad[0]}" if len(plans) > 1 else "plan"
        raise fail(
            f"{len(bad)} of {len(plans)} move(s) without a verified plan; {what}: "
            f"{p.status.value} ({p.message}), worst violation {p.worst_violation:.1e}"
        )


def _write_samples(path: Path, result: PlanResult, cfg: Config) -> None:
    from pkmpipe.artifacts import atomic_write_table, table_metadata
    from pkmpipe.dataset.schema import samples_table

    table = samples_table(result, 0, "plan", cfg.machine)
    meta = table_metadata("plan", cfg)
    meta["pkmpipe.summary"] = json.dumps(result.summary(), sort_keys=True)
    atomic_write_table(table, path, meta)


def _write_moves(path: Path, plans: list, cfg: Config, pairs: Path | None) -> None:
    """The SPEC §9 sample columns of every move (``traj_id`` = its row of the pairs file) and
    the per-move table, in the Parquet metadata (``pkmpipe.moves``) and a sibling CSV."""
    import pyarrow as pa

    from pkmpipe.artifacts import atomic_write_bytes, atomic_write_table, table_metadata
    from pkmpipe.dataset.schema import samples_table

    table = pa.concat_tables(
        [samples_table(p, i, "plan", cfg.machine) for i, p in enumerate(plans)]
    )
    rows = [_move_row(i, p) for i, p in enumerate(plans)]
    meta = table_metadata("plan", cfg, inputs={"pairs": str(pairs)} if pairs else None)
    meta["pkmpipe.moves"] = json.dumps(rows, sort_keys=True)
    if len(plans) == 1:
        meta["pkmpipe.summary"] = json.dumps(plans[0].summary(), sort_keys=True)
    atomic_write_table(table, path, meta)
    header = list(rows[0])
    lines = [",".join(header)] + [",".join(_csv(r[k]) for k in header) for r in rows]
    atomic_write_bytes(path.with_suffix(".moves.csv"), ("\n".join(lines) + "\n").encode())


def _move_row(i: int, p) -> dict:
    return {
        "traj_id": i,
        "stage": p.stage,
        "status": p.status.value,
        "model": p.model,
        "cost": p.cost,
        "travel_time": p.travel_time,
        "worst_violation": p.worst_violation,
        "final_position_error": p.final_position_error,
        "final_speed": p.final_speed,
        "learned_seconds": p.learned_seconds,
        "refine_seconds": p.refine_seconds,
        "learned_cost": p.learned_cost,
        "n_inner": p.n_inner,
    }


def _csv(v: object) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def _write_plot(path: Path, result: PlanResult, cfg: Config) -> None:
    from pkmpipe.artifacts import atomic_write_bytes
    from pkmpipe.evaluation.figures import figure_png, plot_plan

    atomic_write_bytes(path, figure_png(plot_plan(result, cfg, "ALD optimum vs initial guess")))


def _write_move_plot(path: Path, plans: list, cfg: Config) -> None:
    """One move: its Fig. 6-7 panels; several: their paths."""
    from pkmpipe.artifacts import atomic_write_bytes
    from pkmpipe.evaluation.figures import figure_png, plot_move, plot_path

    if len(plans) == 1:
        fig = plot_move(plans[0], cfg)
    else:
        fig = plot_path(
            [(f"{i}: {p.stage}", p) for i, p in enumerate(plans[:12])],
            cfg,
            f"{len(plans)} moves (first 12 shown)",
        )
    atomic_write_bytes(path, figure_png(fig))
