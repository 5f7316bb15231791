"""Entry point of ``pkm``: mounts one module per command."""

from __future__ import annotations

import typer

from cli.config_cmd import config_command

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


def _mount_optional() -> None:
    """Mount the stage commands; each lives in its own module."""
    import importlib

    for module, name, func in (
        ("cli.plan", "plan", "plan_command"),
        ("cli.generate", "generate", "generate_command"),
        ("cli.cluster", "cluster", "cluster_command"),
        ("cli.train", "train", "train_command"),
        ("cli.evaluate", "evaluate", "evaluate_command"),
    ):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name != module:
                raise
            continue
        app.command(name)(getattr(mod, func))


_mount_optional()


def main() -> None:
    app()


if __name__ == "__main__":
    main()
