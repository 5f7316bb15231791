"""Shared CLI plumbing: config options, the run directory, error handling, the console."""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import typer
from rich.console import Console
from rich.markup import escape

from pkmpipe.config import Config, load_config
from pkmpipe.exceptions import PkmpipeError

console = Console()
err_console = Console(stderr=True)

ConfigOption = Annotated[
    Path | None,
    typer.Option("--config", help="TOML configuration file (see `pkm config`).", show_default=False),
]
SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override one key, e.g. --set limits.T_max=8 (repeatable).",
        show_default=False,
    ),
]
RunDirOption = Annotated[
    Path, typer.Option("--run-dir", help="Folder of the pipeline's artifacts.")
]
DEFAULT_RUN_DIR = Path("data")

F = TypeVar("F", bound=Callable[..., Any])


def config_from(config_path: Path | None, overrides: list[str] | None) -> Config:
    """The configuration of a command: defaults, then ``--config``, then ``--set`` overrides."""
    return load_config(config_path, overrides or [])


def fail(message: str, code: int = 1) -> typer.Exit:
    """Print a one-line error on stderr and return the exit to raise."""
    # escape: messages quote user values, which may look like rich markup ("[/x]", "[bold]")
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(code=code)


def user_errors(func: F) -> F:
    """Turn a :class:`PkmpipeError` into a one-line message and exit code 1 (no traceback)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except PkmpipeError as e:
            raise fail(str(e)) from None
        except KeyboardInterrupt:
            raise fail("interrupted; finished work is kept, run the command again to resume",
                       code=130) from None

    return wrapper  # type: ignore[return-value]
