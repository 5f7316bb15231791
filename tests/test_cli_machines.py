"""The other machines at the CLI edge (the five-bar of SPEC §12, the Stewart platform): a pose in
the singular zone, a box beyond the tilt limit or a leg's stroke, a run directory of another
machine, each refused in one line that names the field, the value and the limit, before any
work and with nothing written."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_checks import one_line_error
from typer.testing import CliRunner

from cli.main import app
from pkmpipe.artifacts import config_differences
from pkmpipe.config import Config

FIVE_BAR = ["--config", str(Path(__file__).resolve().parents[1] / "configs" / "five_bar.toml")]
STEWART = ["--set", "machine.kind=stewart"]


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (
            [*STEWART, "--set", "workspace.phi_min=-0.5", "--set", "workspace.phi_max=0.5"],
            [
                "phi in [-0.5, 0.5]",
                "not reachable",
                "beyond the tilt limit machine.tilt_max = 20.00°",
            ],
        ),
        (
            [*STEWART, "--set", "machine.l_max=3.6"],
            [
                "machine.l_max = 3.6",
                "outside the stroke [machine.l_min, machine.l_max] = [2.5, 3.6] m",
            ],
        ),
        (
            [*STEWART, "--set", "workspace.z_min=0.5"],
            [
                "z in [0.5, 2.1]",
                "pose X = (-0.25, -0.25, 0.5,",
                "outside the stroke [machine.l_min, machine.l_max]",
            ],
        ),
        (
            [*FIVE_BAR, "--set", "workspace.y_max=5"],
            ["y in [-0.3, 5.0]", "out of the five-bar's reach", "l1 + l2"],
        ),
    ],
)
def test_an_unreachable_box_names_the_limit_it_passes(args, fragments, tmp_path) -> None:
    out = tmp_path / "out"
    one_line_error(
        CliRunner().invoke(app, ["plan", *args, "--out", str(out / "x.parquet")]), *fragments
    )
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (
            ["--start", "0", "0.05", "--goal", "0.3", "0.5"],
            ["start = (0.0, 0.05) lies in the singular zone: the other assembly mode"],
        ),
        (
            ["--start", "0.3", "0.5", "--goal", "0", "0.45"],
            ["goal = (0.0, 0.45) lies in the singular zone: kappa =", "> limits.kappa_max = 8.0"],
        ),
    ],
)
def test_five_bar_pose_in_the_singular_zone(args, fragments) -> None:
    one_line_error(CliRunner().invoke(app, ["plan", *FIVE_BAR, *args]), *fragments)


@pytest.mark.parametrize("command", ["plan", "generate"])
def test_five_bar_pairs_row_in_the_singular_zone(command, tmp_path) -> None:
    """The row and the reason (assembly mode), from `pkm plan --pairs` (before ALD) as from
    `pkm generate --pairs` (before any folder is made)."""
    pairs = tmp_path / "p.csv"
    pairs.write_text("x0,y0,xT,yT\n0.3,0.5,-0.3,0.5\n0,0.05,0.3,0.5\n")
    run = tmp_path / "run"
    where = ["--run-dir", str(run)] if command == "generate" else ["--out", str(run / "x.parquet")]
    one_line_error(
        CliRunner().invoke(app, [command, *FIVE_BAR, "--pairs", str(pairs), *where]),
        f"--pairs {pairs}: row 2: the start (0, 0.05) lies in the singular zone: the "
        "other assembly mode",
    )
    assert not run.exists()


def test_stewart_pose_outside_the_box_and_of_the_wrong_size() -> None:
    one_line_error(
        CliRunner().invoke(app, ["plan", *STEWART, "--passage", "0 0 2.5 0 0 0"]),
        "passage 1 = (0.0, 0.0, 2.5, 0.0, 0.0, 0.0) is outside the workspace",
        "z in [1.9, 2.1]",
    )
    one_line_error(
        CliRunner().invoke(app, ["plan", *STEWART, "--passage", "0", "0"]), "--passage", "6 numbers"
    )


def test_differences_between_machine_kinds_name_the_kind_only() -> None:
    """Two machines' configurations differ in some 40 keys; the cause is the kind."""
    biglide = Config().to_dict()
    stewart = Config().with_overrides(["machine.kind=stewart"]).to_dict()
    assert config_differences(biglide, stewart) == [
        "machine.kind: biglide -> stewart (another machine)"
    ]
    n20 = Config().with_overrides(["problem.N=12"]).to_dict()
    assert config_differences(biglide, n20) == ["problem.N: 20 -> 12"]
