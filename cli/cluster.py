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
    user_errors,
)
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
    console.print(centers_table(result, units(cfg.machine)))
    console.print(
        f"{result.n_rules} rules from {result.n_rows} training rows "
        f"(inputs: {cfg.train.inputs})" + ("" if result.skipped else f" in {result.seconds:.3f} s")
    )


def centers_table(result: ClusterResult, unit_of: Mapping[str, str]) -> Table:
    """Rule centres in physical units (``unit_of`` each column), the widths (sigma) last."""
    table = Table(title=f"{result.n_rules} rules: cluster centres (physical units)")
    table.add_column("rule", justify="right")
    for i, name in enumerate(result.columns):
        kind = "in" if i < result.n_inputs else "out"
        table.add_column(f"{name} ({unit_of.get(name, '')}) {kind}", justify="right")
    table.add_column("potential", justify="right")
    for j, row in enumerate(result.centers_physical):
        table.add_row(str(j + 1), *(f"{v:.4g}" for v in row), f"{result.potentials[j]:.4g}")
    table.add_row("sigma", *(f"{v:.4g}" for v in result.sigmas_physical), "", style="dim")
    return table
