"""``pkm execute``: moves executed on a plant from a trained model, the Parquet it writes, bad
input as one-line errors naming the field.

One module-scoped model: 8 short moves (``short_pairs``) of N = 10 planned by ALD, clustered and
trained (3 epochs), and the online planner fitted on them (``DIR/model/proposal``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from cli_checks import one_line_error
from typer.testing import CliRunner

from cli.main import app
from pkmpipe.config import Config

SET = ["--set", "problem.N=10", "--set", "dataset.n_trajectories=8", "--set", "train.epochs=3"]
#: The move most tests execute (m): from (-0.4, -1.4) to (0, -1.2).
ONE_MOVE = ("--start", "-0.4", "-1.4", "--goal", "0.0", "-1.2")


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory, short_pairs: np.ndarray) -> Path:
    from pkmpipe.dataset.generate import generate_dataset
    from pkmpipe.fuzzy.stages import run_cluster, run_train
    from pkmpipe.online.training import fit_planner, load_moves, save_planner

    run_dir = tmp_path_factory.mktemp("execute")
    cfg = Config().with_overrides([SET[i + 1] for i in range(0, len(SET), 2)])
    generate_dataset(cfg, run_dir, jobs=1, pairs=short_pairs)
    run_cluster(run_dir, cfg)
    run_train(run_dir, cfg)
    save_planner(fit_planner(load_moves(run_dir, cfg.machine), cfg), run_dir / "model")
    return run_dir / "model"


def invoke(*args: str):
    return CliRunner().invoke(app, ["execute", *args, *SET])


def test_one_move_on_a_heavier_plant(model: Path, tmp_path: Path) -> None:
    out = tmp_path / "one.parquet"
    result = invoke(
        "--model",
        str(model),
        *ONE_MOVE,
        "--plant-set",
        "machine.m_ee=250",
        "--noise",
        "0.01",
        "--seed",
        "3",
        "--out",
        str(out),
    )
    assert result.exit_code == 0, result.output
    for name in ("replan", "open_loop", "stepwise"):
        assert name in result.stdout
    table = pq.read_table(out)
    assert table.num_rows == 3 * 10
    assert set(table.column("controller").to_pylist()) == {"replan", "open_loop", "stepwise"}
    assert set(table.column("traj_id").to_pylist()) == {0}
    for col in ("x", "y", "ax", "ay", "h", "k"):
        assert col in table.column_names
    meta = table.schema.metadata
    ex = json.loads(meta[b"pkmpipe.execute"])
    assert (ex["kp"], ex["kd"]) == (2500.0, 100.0)
    assert ex["force_noise"] == 0.01
    assert ex["seed"] == 3
    assert ex["plant_machine"]["m_ee"] == 250.0
    assert ex["model_machine"]["m_ee"] == 200.0
    assert json.loads(meta[b"pkmpipe.config"])["execute"]["force_noise"] == 0.01
    replan = ex["moves"][0]["replan"]
    assert replan["final_position_error"] < 1e-3
    rows = table.filter(pa.compute.equal(table.column("controller"), "replan"))
    assert rows.column("x").to_pylist()[0] == pytest.approx(-0.4, abs=1e-12)  # noise-free start


def test_pairs_file_gives_traj_ids_by_row(model: Path, tmp_path: Path) -> None:
    pairs = tmp_path / "moves.csv"
    pairs.write_text("x0,y0,xT,yT\n-0.4,-1.4,0.0,-1.2\n0.3,-1.0,0.1,-1.3\n")
    out = tmp_path / "two.parquet"
    result = invoke(
        "--model",
        str(model),
        "--pairs",
        str(pairs),
        "--controller",
        "replan",
        "--no-optimum",
        "--out",
        str(out),
        "--json",
    )
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert list(summary) == ["replan"]
    assert summary["replan"]["n_moves"] == 2
    table = pq.read_table(out)
    assert table.column("traj_id").to_pylist() == [0] * 10 + [1] * 10


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--plant-set", "machine.mass=250"], ["--plant-set machine.mass=250", "unknown key"]),
        (["--plant-set", "machine.m_ee=-5"], ["machine.m_ee = -5.0", "> 0"]),
        (["--noise", "0.7"], ["--noise 0.7: execute.force_noise = 0.7", "[0, 0.5]"]),
        (["--noise", "inf"], ["--noise inf", "finite"]),
        (["--seed", "-3"], ["--seed -3: execute.seed = -3"]),
        (["--pairs", "nowhere.csv"], ["either --pairs"]),
        (
            ["--plant-set", "machine.kind=five_bar"],
            ["--plant-set machine.kind=five_bar", "machine.kind = biglide", "cannot change"],
        ),
        (["--plant-set", "machine.m_ee"], ["--plant-set 'machine.m_ee'", "section.key=value"]),
        (["--plant-set", "machine.m_ee=1e400"], ["--plant-set machine.m_ee=1e400", "finite"]),
        (["--controller", "foo"], ["--controller foo", "replan, open_loop, stepwise"]),
    ],
)
def test_bad_input_is_one_line_naming_the_field(
    model: Path, args: list[str], fragments: list[str], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    result = invoke(
        "--model",
        str(model),
        *ONE_MOVE,
        "--out",
        str(out / "x.parquet"),
        *args,
    )
    one_line_error(result, *fragments)
    assert not out.exists()


def test_moves_are_checked_before_execution(model: Path, tmp_path: Path) -> None:
    """A learned planner plans between two distinct poses: a start equal to its goal is refused
    up front (naming the pair's row in a file), as duplicate rows are."""
    one_line_error(
        invoke("--model", str(model), "--start", "0", "-1", "--goal", "0", "-1"),
        "start = goal = (0.0, -1.0)",
        "coincide",
    )
    pairs = tmp_path / "p.csv"
    pairs.write_text("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0,-1,0,-1\n")
    one_line_error(
        invoke("--model", str(model), "--pairs", str(pairs)), "row 2: start and goal coincide"
    )
    pairs.write_text("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0,-1,0.3,-1.5\n")
    one_line_error(invoke("--model", str(model), "--pairs", str(pairs)), "rows 1 and 2")


def test_model_folder_is_checked_and_a_run_directory_is_read(model: Path, tmp_path: Path) -> None:
    one_line_error(
        invoke("--model", str(tmp_path / "nope"), "--start", "0", "-1", "--goal", "0.3", "-1.5"),
        "--model",
        "no such directory",
    )
    # the run directory (DIR) for DIR/model, as `pkm plan --model` takes it
    result = invoke(
        "--model",
        str(model.parent),
        *ONE_MOVE,
        "--controller",
        "stepwise",
        "--controller",
        "replan",
        "--no-optimum",
        "--json",
    )
    assert result.exit_code == 0, result.output
    assert set(json.loads(result.stdout)) == {"stepwise", "replan"}


def test_without_config_the_model_settings_are_used(model: Path) -> None:
    """No --config/--set: the model's own configuration (N = 10 here, not the default 20)."""
    result = CliRunner().invoke(
        app,
        [
            "execute",
            "--model",
            str(model),
            *ONE_MOVE,
            "--controller",
            "replan",
            "--no-optimum",
            "--json",
        ],
    )
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["replan"]["n_moves"] == 1


def test_missing_moves_and_outside_points(model: Path) -> None:
    one_line_error(invoke("--model", str(model)), "--start X Y and --goal X Y")
    one_line_error(
        invoke("--model", str(model), "--start", "-0.4", "-1.4", "--goal", "0.95", "-1.2"),
        "goal = (0.95, -1.2) is outside the workspace",
    )


def test_the_plant_line_names_changed_parameters_not_caches() -> None:
    import dataclasses

    from cli.execute import plant_changes
    from pkmpipe.machine.stewart import Stewart

    model, plant = Stewart(), Stewart(m_p=1000.0)
    plant.inverse_kinematics(np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0]))  # fills its array cache
    assert plant_changes(model, plant) == {"m_p": 1000.0}
    assert plant_changes(model, dataclasses.replace(model)) == {}
