"""``pkm train``: train NeFuMOP on the data set with the rules of ``pkm cluster``."""

from __future__ import annotations

import math
from typing import Annotated

from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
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
from pkmpipe.formatting import TextTable
from pkmpipe.formatting import number as _fmt
from pkmpipe.fuzzy.stages import SPLITS, TrainResult, run_train


@user_errors
def train_command(
    run_dir: RunDirOption = DEFAULT_RUN_DIR,
    config: ConfigOption = None,
    set_: SetOption = None,
    force: Annotated[bool, force_option("model")] = False,
    wait: WaitOption = False,
) -> None:
    """Train NeFuMOP (hybrid LSE / Levenberg-Marquardt) on DIR/dataset; write DIR/model."""
    cfg = config_from(config, set_)
    progress = StageProgress(
        TextColumn("epoch"),
        MofNCompleteColumn(),
        BarColumn(),
        TextColumn("train RMS {task.fields[train]}"),
        TextColumn("check RMS {task.fields[check]}"),
        TextColumn("damping {task.fields[damping]}"),
        TimeElapsedColumn(),
        transient=False,
        description="train",
        total=cfg.train.epochs,
        train="–",
        check="–",
        damping="–",
    )

    def on_epoch(epoch: int, train_rms: float, check_rms: float, damping: float) -> None:
        progress.update(
            completed=epoch,
            train=f"{train_rms:.5f}",
            check="–" if math.isnan(check_rms) else f"{check_rms:.5f}",
            damping=f"{damping:.1e}",
        )

    with progress:
        result = run_train(run_dir, cfg, force=force, callback=on_epoch, wait=wait)
    print_outcome(result)
    print_table(rms_table(result))
    p = result.planner
    kept = (
        f"kept epoch {result.best_epoch} of {result.n_epochs} (lowest checking RMS)"
        if result.metrics["check"]["n"]
        else f"no checking rows, so no epoch selected: kept the final epoch, {result.n_epochs}"
    )
    console.print(
        f"{p.n_rules} rules, {p.consequent} consequents, inputs {', '.join(p.input_names)}; "
        f"{kept}; training {result.seconds:.2f} s"
    )
    proposal = result.manifest.get("extra", {}).get("proposal", {})
    if proposal.get("skipped"):
        console.print(f"online planner (whole moves): not trained: {proposal['skipped']}")
    elif proposal:
        print_table(proposal_table(proposal))


def proposal_table(proposal: dict) -> Table:
    """The online planner's proposal models as planners on the checking split."""
    selected = proposal.get("selected") or []
    table = Table(title="Online planner (SPEC §10): proposal models on the checking split")
    for col in ("model", "feasible (no ALD)", "cost ratio median", "cost ratio max", "fit s"):
        table.add_column(col, justify="right")
    for name, fig in (proposal.get("checking") or {}).items():
        mark = " (selected)" if name in selected else ""
        table.add_row(
            f"{name}{mark}",
            _pct(fig.get("feasible_share")),
            _ratio(fig.get("cost_ratio_median")),
            _ratio(fig.get("cost_ratio_max")),
            _fmt((proposal.get("fit_seconds") or {}).get(name), ".3g"),
        )
    return table


def _ratio(v: float | None) -> str:
    return "–" if v is None else f"{v:.5f}"


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.0f}%"


def rms_text(result: TrainResult) -> TextTable:
    """RMS error per split: normalized (all outputs, and each one) and each output in its
    units."""
    outputs, unit_of = result.planner.output_names, result.planner.units
    header = [
        "split",
        "rows",
        "all (norm.)",
        *(f"{o} (norm.)" for o in outputs),
        *(f"{o} ({unit_of.get(o, '')})" for o in outputs),
    ]
    rows = []
    for split in SPLITS:
        entry = result.metrics[split]
        norm, phys = entry["normalized"], entry["physical"]
        rows.append(
            [
                split,
                str(entry["n"]),
                _fmt(norm["all"]),
                *(_fmt(norm[o]) for o in outputs),
                *(_fmt(phys[o]) for o in outputs),
            ]
        )
    return TextTable.of(header, rows)


def rms_table(result: TrainResult) -> Table:
    """:func:`rms_text` on the console."""
    return rich_table("NeFuMOP RMS error per split", rms_text(result), left=("split",))
