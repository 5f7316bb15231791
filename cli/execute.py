"""``pkm execute``: execute planned moves on a plant that differs from the model (SPEC §11)."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.table import Table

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
    seed_value,
    user_errors,
    user_moves,
)
from pkmpipe.exceptions import PkmpipeError

if TYPE_CHECKING:
    from pkmpipe.config import Config
    from pkmpipe.execution.run import ControllerSummary, ExecutionReport
    from pkmpipe.fuzzy.planner import OnlinePlanner
    from pkmpipe.machine.base import Machine
    from pkmpipe.online.planner import MultiStagePlanner

#: Moves listed one by one in a controller's table; beyond this, only the summary.
MAX_MOVE_ROWS = 20


@user_errors
def execute_command(
    model: Annotated[
        Path,
        typer.Option(
            help="The trained model folder (DIR/model of `pkm train`, or the run "
            "directory DIR); without --config/--set, its settings are used."
        ),
    ],
    pairs: Annotated[
        Path | None,
        typer.Option(
            help="Moves: CSV or Parquet with columns x0, y0, xT, yT (m).", show_default=False
        ),
    ] = None,
    start: Annotated[
        str | None, pose_option("Start X Y (the machine's task coordinates), at rest (one move).")
    ] = None,
    goal: Annotated[
        str | None, pose_option("Goal X Y (the task coordinates), at rest (one move).")
    ] = None,
    plant_set: Annotated[
        list[str] | None,
        typer.Option(
            "--plant-set",
            help="A plant parameter, e.g. --plant-set machine.m_ee=250 (repeatable; any "
            "machine.* key; default: the model's).",
            show_default=False,
        ),
    ] = None,
    noise: Annotated[
        float | None,
        typer.Option(
            help="Relative actuator-force noise (execute.force_noise), in [0, 0.5].",
            show_default=False,
        ),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(help="Noise seed (execute.seed).", show_default=False, parser=seed_value),
    ] = None,
    controller: Annotated[
        list[str] | None,
        typer.Option(
            help="Controllers to run (repeatable): replan, open_loop, stepwise (default: all).",
            show_default=False,
        ),
    ] = None,
    optimum: Annotated[
        bool, typer.Option(help="Plan the true-plant ALD optimum of every move (cost ratios).")
    ] = True,
    out: Annotated[
        Path | None, typer.Option(help="Write the executed samples as Parquet.", show_default=False)
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON summary only.")] = False,
    config: ConfigOption = None,
    set_: SetOption = None,
) -> None:
    """Execute moves with the re-planning controller and its baselines on a plant."""
    from pkmpipe.execution.plant import plant_machine
    from pkmpipe.execution.run import CONTROLLERS, execute_moves

    model = model_folder(model)
    cfg = config_from(config, set_)
    if config is None and not set_:
        cfg = trained_config(model) or cfg  # as `pkm plan --model`: the model's own settings
    for option, value, key in (
        ("--noise", noise, "execute.force_noise"),
        ("--seed", seed, "execute.seed"),
    ):
        if value is not None:
            try:
                cfg = cfg.with_overrides([f"{key}={value!r}"])
            except PkmpipeError as e:
                raise fail(f"{option} {value}: {e}") from None
    names = tuple(dict.fromkeys(controller or CONTROLLERS))
    for name in names:
        if name not in CONTROLLERS:
            raise fail(f"--controller {name}: not a controller; allowed: {', '.join(CONTROLLERS)}")
    plant = plant_machine(cfg, plant_set or [])
    out = output_file(out, "--out", (".parquet",))
    if pairs is not None and (start is not None or goal is not None):
        raise fail("give either --pairs FILE or --start X Y --goal X Y, not both")
    if pairs is None and (start is None or goal is None):
        raise fail("give the moves: --pairs FILE, or --start X Y and --goal X Y")
    d = cfg.machine.n_dof
    moves = user_moves(
        cfg,
        pairs,
        None if start is None else parse_pose("--start", start, d),
        None if goal is None else parse_pose("--goal", goal, d),
        distinct=True,
    )
    n = moves.shape[1] // 2
    starts, goals = moves[:, :n], moves[:, n:]
    planner, stepwise = _load_models(model, cfg, names)
    with contextlib.nullcontext() if as_json else console.status("executing on the plant…"):
        report = execute_moves(
            starts,
            goals,
            cfg,
            plant,
            planner=planner,
            stepwise=stepwise,
            controllers=names,
            optimum=optimum,
        )
    if out is not None:
        _write(out, report, cfg)
    if as_json:
        typer.echo(
            json.dumps(_json_ready({k: s.to_dict() for k, s in report.summaries.items()}), indent=2)
        )
        return
    console.print(
        f"plant: {plant_changes(cfg.machine, plant) or 'the model itself'}; force noise "
        f"{report.plant.force_noise:g}; gains kp = {cfg.execute.kp:g} 1/s², "
        f"kd = {cfg.execute.kd:g} 1/s"
    )
    for name in report.executions:
        print_table(move_table(report, name))
    print_table(summary_table(report))
    print_written(out)


def plant_changes(model: Machine, plant: Machine) -> dict[str, Any]:
    """The parameters in which ``plant`` differs from ``model``, ``{name: plant's value}``
    (the constructor's fields: not a cache such as the platform's ``_cache``)."""
    import dataclasses

    return {
        f.name: getattr(plant, f.name)
        for f in dataclasses.fields(plant)  # type: ignore[arg-type]
        if f.init and getattr(model, f.name) != getattr(plant, f.name)
    }


def trained_config(model: Path) -> Config | None:
    """The configuration the model folder's train stage recorded (its manifest), if any."""
    from pkmpipe.artifacts import MANIFEST, read_manifest
    from pkmpipe.config import Config

    if not (model / MANIFEST).is_file():
        return None
    try:
        return Config.from_dict(read_manifest(model)["config"])
    except (KeyError, PkmpipeError):
        return None  # the planners' own checks name what is wrong with the folder


def _load_models(
    model: Path, cfg: Config, names: tuple[str, ...]
) -> tuple[MultiStagePlanner | None, OnlinePlanner | None]:
    """The online planner (nominal plans) and the step-wise NeFuMOP the controllers need."""
    planner = stepwise = None
    if "replan" in names or "open_loop" in names:
        from pkmpipe.online.planner import MultiStagePlanner

        planner = MultiStagePlanner.load(model, cfg)
    if "stepwise" in names:
        from pkmpipe.fuzzy.planner import OnlinePlanner

        stepwise = OnlinePlanner.load(model)
    return planner, stepwise


def _json_ready(obj: object) -> object:
    from pkmpipe.artifacts import json_ready

    return json_ready(obj)


def _write(path: Path, report: ExecutionReport, cfg: Config) -> None:
    from pkmpipe.artifacts import atomic_write_table, table_metadata

    meta = table_metadata("execute", cfg, seed=report.seed)
    meta["pkmpipe.execute"] = json.dumps(_json_ready(report.metadata()), sort_keys=True)
    atomic_write_table(report.samples_table(), path, meta)


def _e(x: float) -> str:
    return "–" if x != x else f"{x:.1e}"


def move_table(report: ExecutionReport, name: str) -> Table:
    """The moves of one controller: final errors, saturation, cost ratio."""
    sc = report.scores[name]
    ratio = report.cost_ratio(name)
    tol_p, tol_v = report.tolerances
    table = Table(title=f"{name}: per move (target: within {tol_p:g} m and {tol_v:g} m/s)")
    for col in (
        "move",
        "final error (m)",
        "final speed (m/s)",
        "worst force / limit",
        "saturated periods",
        "cost ratio",
        "travel time (s)",
    ):
        table.add_column(col, justify="right")
    B = sc.cost.size
    for i in range(min(B, MAX_MOVE_ROWS)):
        ok = sc.final_position_error[i] <= tol_p and sc.final_speed[i] <= tol_v
        mark = "" if ok else "[red]"
        table.add_row(
            str(i) + (" (diverged)" if sc.diverged[i] else ""),
            f"{mark}{_e(sc.final_position_error[i])}",
            f"{mark}{_e(sc.final_speed[i])}",
            f"{sc.worst_saturation[i]:.3f}",
            str(int(sc.saturated_periods[i])),
            f"{ratio[i]:.4f}",
            f"{sc.travel_time[i]:.3f}",
        )
    if B > MAX_MOVE_ROWS:
        table.caption = f"first {MAX_MOVE_ROWS} of {B} moves"
    return table


def summary_table(report: ExecutionReport) -> Table:
    """One row per controller: the targets' figures (errors, saturation, cost, computation)."""
    tol_p, tol_v = report.tolerances
    table = Table(
        title="Every controller on the plant (same moves, same noise)",
        caption=f"within: final error <= {tol_p:g} m and speed <= {tol_v:g} m/s; "
        "sat.: share of periods whose commanded force passed a limit; "
        "cost ratio: median over the moves, to the true-plant ALD optimum; "
        "plan: the controller's computation per sample and move, median",
    )
    for col in SUMMARY_COLUMNS:
        table.add_column(col, justify="right")
    for s in report.summaries.values():
        table.add_row(*summary_row(s))
    return table


#: Columns of :func:`summary_row`.
SUMMARY_COLUMNS = (
    "controller",
    "within",
    "error med (m)",
    "error max (m)",
    "speed max (m/s)",
    "sat.",
    "cost ratio",
    "plan (s)",
)


def summary_row(s: ControllerSummary) -> list[str]:
    within = f"{s.n_within}/{s.n_moves}" + (f" ({s.n_diverged} div.)" if s.n_diverged else "")
    return [
        s.controller,
        within,
        _e(s.final_position_error["median"]),
        _e(s.final_position_error["max"]),
        _e(s.final_speed["max"]),
        f"{100 * s.saturated_share:.1f}%",
        f"{s.cost_ratio['median']:.4f}",
        _e(s.plan_seconds_per_sample["median"]),
    ]
