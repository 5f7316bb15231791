"""Entry point of ``pkm``: mounts one module per command."""

from __future__ import annotations

import typer

from cli.cluster import cluster_command
from cli.common import PoseCommand
from cli.config_cmd import config_command
from cli.evaluate import evaluate_command
from cli.execute import execute_command
from cli.generate import generate_command
from cli.plan import plan_command
from cli.train import train_command

app = typer.Typer(
    name="pkm",
    help="Data-driven multi-stage motion planning of parallel kinematic machines.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Data-driven multi-stage motion planning of parallel kinematic machines."""


app.command("config")(config_command)
app.command("plan", cls=PoseCommand)(plan_command)
app.command("generate")(generate_command)
app.command("cluster")(cluster_command)
app.command("train")(train_command)
app.command("evaluate")(evaluate_command)
app.command("execute", cls=PoseCommand)(execute_command)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
