"""``pkm cluster``: subtractive clustering of the data set's training split into rules."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated

from rich.table import Table

from cli.common import (
    DEFAULT_RUN_DIR,
    ConfigOption,
    RunDirOption,
    SetOption,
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
from pkmpipe.formatting import number as _f
from pkmpipe.fuzzy.stages import ClusterResult, run_cluster
from pkmpipe.machine.names import units


@user_errors
def cluster_command(
    run_dir: RunDirOption = DEFAULT_RUN_DIR,
    config: ConfigOption = None,
    set_: SetOption = None,
    force: Annotated[bool, force_option("clusters")] = False,
    wait: WaitOption = False,
) -> None:
    """Cluster DIR/dataset (training split) into fuzzy rules; write DIR/clusters."""
    cfg = config_from(config, set_)
    with console.status("clustering…"):
        result = run_cluster(run_dir, cfg, force=force, wait=wait)
    print_outcome(result)
    print_table(centers_table(result, units(cfg.machine)))
    console.print(
        f"{result.n_rules} rules from {result.n_rows} training rows "
        f"(inputs: {cfg.train.inputs})" + ("" if result.skipped else f" in {result.seconds:.3f} s")
    )


def centers_text(result: ClusterResult, unit_of: Mapping[str, str]) -> TextTable:
    """Rule centres in physical units (``unit_of`` each column), each column named with its
    unit and kind (``in``: a premise dimension, ``out``: an output), the widths (sigma) last."""

    def title(i: int, name: str) -> str:
        unit = unit_of.get(name, "")
        return " ".join(
            [name, *([f"({unit})"] if unit else []), "in" if i < result.n_inputs else "out"]
        )

    header = ["rule", *(title(i, name) for i, name in enumerate(result.columns)), "potential"]
    rows = [
        [str(j + 1), *(_f(v) for v in row), _f(result.potentials[j])]
        for j, row in enumerate(result.centers_physical)
    ]
    rows.append(["sigma", *(_f(v) for v in result.sigmas_physical), ""])
    return TextTable.of(header, rows)


def centers_table(result: ClusterResult, unit_of: Mapping[str, str]) -> Table:
    """:func:`centers_text` on the console, the widths' row dimmed."""
    text = centers_text(result, unit_of)
    title = f"{result.n_rules} rules: cluster centres (physical units)"
    return rich_table(title, text, dim_rows=(len(text.rows) - 1,))
