"""``pkm config``: full TOML on stdout, ``--config`` and ``--set``, one-line errors."""

from __future__ import annotations

import tomllib

import pytest
from cli_checks import one_line_error
from typer.testing import CliRunner

from cli.main import app
from pkmpipe.config import Config


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def test_config_prints_default_toml(runner):
    result = runner.invoke(app, ["config"])
    assert result.exit_code == 0, result.output
    assert result.stderr == ""
    assert Config.from_dict(tomllib.loads(result.stdout)) == Config()
    assert result.stdout == Config().to_toml()


def test_config_set_overrides(runner):
    result = runner.invoke(
        app,
        [
            "config",
            "--set",
            "machine.m_ee=250",
            "--set",
            "limits.T_max=8",
            "--set",
            "train.inputs=state+goal",
        ],
    )
    assert result.exit_code == 0, result.output
    cfg = Config.from_dict(tomllib.loads(result.stdout))
    assert cfg.machine.m_ee == 250.0
    assert cfg.limits.T_max == 8.0
    assert cfg.train.inputs == "state+goal"
    assert cfg == Config().with_overrides(
        ["machine.m_ee=250", "limits.T_max=8", "train.inputs=state+goal"]
    )


def test_config_file_then_set(runner, tmp_path):
    path = tmp_path / "run.toml"
    path.write_text("[dataset]\nseed = 5\nn_trajectories = 40\n")
    result = runner.invoke(
        app, ["config", "--config", str(path), "--set", "dataset.n_trajectories=12"]
    )
    assert result.exit_code == 0, result.output
    cfg = Config.from_dict(tomllib.loads(result.stdout))
    assert (cfg.dataset.seed, cfg.dataset.n_trajectories) == (5, 12)


def test_config_output_feeds_back_as_config_file(runner, tmp_path):
    first = runner.invoke(
        app,
        [
            "config",
            "--set",
            "cost.w_t=0",
            "--set",
            "machine.g_y=-9.81",
            "--set",
            "limits.tau_max=[16000.0, 17000.0]",
            "--set",
            "limits.tau_min=[-16000.0, -17000.0]",
        ],
    )
    assert first.exit_code == 0, first.output
    path = tmp_path / "out.toml"
    path.write_text(first.stdout)
    second = runner.invoke(app, ["config", "--config", str(path)])
    assert second.exit_code == 0, second.output
    assert second.stdout == first.stdout


@pytest.mark.parametrize(
    ("item", "fragments"),
    [
        ("machine.m_ee=-5", ["machine.m_ee", "-5"]),
        ("machine.m_ee=nan", ["machine.m_ee", "nan"]),
        ("machine.L=1.0", ["machine.L", "1.0"]),
        ("limits.h_max=0.001", ["limits.h_max", "0.001"]),
        ("problem.N=2.5", ["problem.N", "2.5"]),
        ("foo.bar=1", ["foo", "bar"]),
        # the long list of allowed keys must not be wrapped onto a second line
        ("machine.mass=3", ["machine.mass", "3", "m_ee"]),
        ("cost.quadrature=simpson", ["cost.quadrature", "simpson"]),
        # values that look like rich markup are printed verbatim, not interpreted
        ("cost.quadrature=[bold]x", ["cost.quadrature", "[bold]x"]),
        ("cost.quadrature=[/x]", ["cost.quadrature", "[/x]"]),
        ("limits.tau_max=[1.0]", ["limits.tau_max", "[1.0]"]),
        ("nonsense", ["nonsense", "section.key=value"]),
        ("machine.kind=delta", ["machine.kind = 'delta'", "allowed: biglide"]),
        ("workspace.z_min=0", ["unknown key workspace.z_min", "machine.kind = biglide"]),
    ],
)
def test_bad_set_is_a_one_line_error(runner, item, fragments):
    result = runner.invoke(app, ["config", "--set", item])
    one_line_error(result, *fragments)


def test_bad_config_file_is_a_one_line_error(runner, tmp_path):
    missing = tmp_path / "missing.toml"
    one_line_error(
        runner.invoke(app, ["config", "--config", str(missing)]), "missing.toml", "cannot read"
    )
    bad = tmp_path / "bad.toml"
    bad.write_text("[machine\n")
    one_line_error(
        runner.invoke(app, ["config", "--config", str(bad)]), "bad.toml", "not valid TOML"
    )


def test_help_lists_the_config_command(runner):
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "config" in result.stdout


def test_config_of_another_kind(runner):
    result = runner.invoke(app, ["config", "--set", "machine.kind=stewart"])
    assert result.exit_code == 0, result.output
    data = tomllib.loads(result.stdout)
    assert data["machine"]["kind"] == "stewart"
    assert {"x_min", "psi_max"} <= set(data["workspace"])
    assert Config.from_dict(data) == Config().with_overrides(["machine.kind=stewart"])
