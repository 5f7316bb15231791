"""Entry point of ``pkm``: mounts one module per command."""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import typer

from cli.cluster import cluster_command
from cli.common import PoseCommand
from cli.config_cmd import config_command
from cli.evaluate import evaluate_command
from cli.execute import execute_command
from cli.generate import generate_command
from cli.plan import plan_command
from cli.train import train_command

#: The click exceptions as this typer raises them (typer 0.25 and later carry their own click).
_errors = sys.modules[typer.BadParameter.__module__]
_NO_ARGS = getattr(_errors, "NoArgsIsHelpError", ())


class _Commands(typer.core.TyperGroup):
    """``pkm``'s command group: click's own usage errors (an unknown option, a missing value, a
    value of the wrong type) are one line on stderr like every other user error, ``error: pkm
    plan: No such option: --bogus (see pkm plan --help)``, with click's exit code 2."""

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        kw: dict[str, Any] = {
            "args": args,
            "prog_name": prog_name,
            "complete_var": complete_var,
            "windows_expand_args": windows_expand_args,
            **extra,
        }
        if not standalone_mode:
            return super().main(standalone_mode=False, **kw)
        try:
            rv = super().main(standalone_mode=False, **kw)
        except _NO_ARGS as e:  # bare `pkm`: the help, as click shows it
            typer.echo(e.ctx.get_help(), err=True)
            sys.exit(e.exit_code)
        except _errors.ClickException as e:
            ctx = getattr(e, "ctx", None)
            where = ctx.command_path if ctx is not None else "pkm"
            hint = f" (see {where} --help)" if isinstance(e, _errors.UsageError) else ""
            typer.echo(f"error: {where}: {' '.join(e.format_message().split())}{hint}", err=True)
            sys.exit(e.exit_code)
        except typer.Abort:
            typer.echo("Aborted!", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    name="pkm",
    cls=_Commands,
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
