"""``pkm config``: print the full configuration as TOML."""

from __future__ import annotations

import typer

from cli.common import ConfigOption, SetOption, config_from, user_errors


@user_errors
def config_command(config: ConfigOption = None, set_: SetOption = None) -> None:
    """Print the complete configuration (defaults + --config + --set) as TOML on stdout."""
    typer.echo(config_from(config, set_).to_toml(), nl=False)
