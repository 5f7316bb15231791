"""``pkm plan``: the paper case end to end (JSON, Parquet, PNG), bad inputs as one-line errors,
an infeasible plan as a non-zero exit that names what it violates."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from cli_checks import one_line_error
from typer.testing import CliRunner

from cli.main import app
from pkmpipe.config import Config
from pkmpipe.machine import condition_number, inverse_dynamics, inverse_kinematics

SAMPLE_COLUMNS = [
    "traj_id", "k", "split", "t", "x", "y", "xd", "yd", "ax", "ay", "tau1", "tau2",
    "tau1_end", "tau2_end", "h", "q1", "q2", "q1d", "q2d", "kappa",
]  # fmt: skip


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


@pytest.fixture(scope="module")
def paper_run(runner, tmp_path_factory):
    """One solve of the default (paper) case, writing every artifact ``pkm plan`` offers."""
    d = tmp_path_factory.mktemp("plan")
    out, png = d / "x.parquet", d / "x.png"
    result = runner.invoke(app, ["plan", "--json", "--out", str(out), "--plot", str(png)])
    return result, out, png


# --- the paper case --------------------------------------------------------------------------


def test_plan_json_on_the_paper_case(paper_run):
    result, _, _ = paper_run
    assert result.exit_code == 0, (result.stdout, result.stderr)
    assert "Traceback" not in result.output
    summary = json.loads(result.stdout)
    assert summary["status"] == "converged"
    assert summary["max_violation"] <= 1e-6
    assert 0 < summary["travel_time"] <= 10.0
    assert summary["cost"] == pytest.approx(
        summary["cost_energy"] + summary["cost_kinetic"] + summary["cost_time"], rel=1e-12
    )


def test_plan_out_writes_the_sample_columns(paper_run):
    result, out, _ = paper_run
    assert result.exit_code == 0, result.stderr
    table = pq.read_table(out)
    assert table.column_names == SAMPLE_COLUMNS
    cols = {c: table.column(c).to_numpy() for c in SAMPLE_COLUMNS}
    N = Config().problem.N
    assert table.num_rows == N
    np.testing.assert_array_equal(cols["k"], np.arange(N))
    assert str(table.schema.field("traj_id").type) == "int32"
    assert str(table.schema.field("k").type) == "int16"
    for c in SAMPLE_COLUMNS[3:]:
        assert str(table.schema.field(c).type) == "double", c
    # the rows are one trajectory of the exact dynamics, from the paper start to its goal
    h = cols["h"]
    X = np.stack([cols["x"], cols["y"]], 1)
    Xd = np.stack([cols["xd"], cols["yd"]], 1)
    a = np.stack([cols["ax"], cols["ay"]], 1)
    np.testing.assert_allclose(X[0], [-0.7, -1.1], atol=1e-15)
    np.testing.assert_allclose(Xd[0], [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(cols["t"], np.concatenate([[0.0], np.cumsum(h)[:-1]]), atol=1e-12)
    X1 = X + h[:, None] * Xd + 0.5 * h[:, None] ** 2 * a
    Xd1 = Xd + h[:, None] * a
    np.testing.assert_allclose(X1[:-1], X[1:], atol=1e-12)
    np.testing.assert_allclose(Xd1[:-1], Xd[1:], atol=1e-12)
    np.testing.assert_allclose(X1[-1], [0.7, -1.6], atol=1e-9)
    np.testing.assert_allclose(Xd1[-1], [0.0, 0.0], atol=1e-9)
    # forces at both ends, joints and conditioning from the machine model
    m = Config().machine
    tau = np.stack([cols["tau1"], cols["tau2"]], 1)
    tau_end = np.stack([cols["tau1_end"], cols["tau2_end"]], 1)
    np.testing.assert_allclose(tau, inverse_dynamics(X, Xd, a, m), rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(tau_end, inverse_dynamics(X1, Xd1, a, m), rtol=1e-10, atol=1e-8)
    q = inverse_kinematics(X, m)
    np.testing.assert_allclose(np.stack([cols["q1"], cols["q2"]], 1), q, atol=1e-12)
    np.testing.assert_allclose(cols["kappa"], condition_number(X[:, 0], m), rtol=1e-12)
    # the configuration travels with the data
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    assert Config.from_dict(json.loads(meta["pkmpipe.config"])) == Config()
    assert meta["pkmpipe.config_hash"] == Config().hash()
    assert json.loads(meta["pkmpipe.summary"])["status"] == "converged"


def test_plan_plot_writes_a_png(paper_run):
    result, _, png = paper_run
    assert result.exit_code == 0, result.stderr
    data = png.read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n")
    assert len(data) > 10_000


def test_plan_rich_output_on_a_short_move(runner):
    result = runner.invoke(app, ["plan", "--start", "0", "-1", "--goal", "0.3", "-1.2"])
    assert result.exit_code == 0, (result.stdout, result.stderr)
    assert "Traceback" not in result.output
    assert "ALD convergence" in result.stdout
    assert "converged" in result.stdout
    assert "active constraints" in result.stdout


# --- bad inputs: one line, the field and the value, exit 1 ---------------------------------


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--start", "0.9", "-1.0"], ["start = (0.9, -1.0)", "outside the workspace"]),
        (["--goal", "0", "-2"], ["goal = (0.0, -2.0)", "outside the workspace"]),
        (["--start", "-0.7", "-0.1"], ["start = (-0.7, -0.1)", "outside the workspace"]),
        (["--set", "limits.h_min=-1"], ["limits.h_min = -1.0", "must be > 0"]),
        (["--set", "limits.tau_max=[1,2,3]"], ["limits.tau_max = [1, 2, 3]", "2 values"]),
        (["--set", "limits.nope=1"], ["limits.nope", "unknown key"]),
        (["--set", "nosection.key=1"], ["nosection", "unknown section"]),
        (["--set", "limits.T_max"], ["limits.T_max", "expected section.key=value"]),
        (["--passage", "0.1"], ["--passage '0.1'", "expected two numbers X Y (m)"]),
        (["--passage", "0.1", "--energy-only"], ["--passage '0.1'", "expected two numbers"]),
        (["--passage", "a b"], ["--passage 'a b'", "expected two numbers"]),
        (["--passage", "0 -1.4 2"], ["--passage '0 -1.4 2'", "expected two numbers"]),
        (["--passage", "0.9 -1.0"], ["passage 1 = (0.9, -1.0)", "outside the workspace"]),
        (["--circle", "--passage", "0 -1.4"], ["--circle", "--passage"]),
        (["--energy-only", "--set", "limits.T_max=20"], ["energy-only", "T_max / N = 1 s"]),
    ],
)
def test_plan_bad_input_is_a_one_line_error(runner, args, fragments):
    one_line_error(runner.invoke(app, ["plan", *args]), *fragments)


def test_plan_missing_config_file(runner, tmp_path):
    missing = tmp_path / "missing.toml"
    one_line_error(
        runner.invoke(app, ["plan", "--config", str(missing)]),
        f"--config {missing}",
        "cannot read",
    )


def test_plan_bad_config_file(runner, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[limits]\nv_max = -0.2\n")
    one_line_error(runner.invoke(app, ["plan", "--config", str(bad)]), "limits.v_max = -0.2", "> 0")


# --- an infeasible plan --------------------------------------------------------------------


def test_plan_infeasible_exits_non_zero_and_names_the_violations(runner):
    result = runner.invoke(app, ["plan", "--json", "--set", "limits.T_max=2"])
    assert result.exit_code != 0
    assert "Traceback" not in result.output
    summary = json.loads(result.stdout)
    assert summary["status"] == "infeasible"
    violated = [k for k, v in summary["violations"].items() if v > 1e-6]
    assert violated
    err = result.stderr
    assert err.startswith("error: plan infeasible")
    assert err.count("\n") == 1, err
    assert "violated: " in err
    for kind in violated:
        assert kind in err
    assert "travel_time" in violated or "velocity" in violated


# --- the multi-stage online planner: --model, --pairs (SPEC §10) ---------------------------

MOVE = ["--start", "-0.5", "-1.2", "--goal", "0.4", "-1.5"]


def test_plan_with_a_model_json(runner, online_model_dir):
    res = runner.invoke(app, ["plan", "--model", str(online_model_dir), "--json", *MOVE])
    assert res.exit_code == 0, res.output
    s = json.loads(res.stdout)
    assert s["stage"] == "learned"
    assert s["status"] == "feasible"
    assert s["worst_violation"] <= 1e-6
    assert s["final_position_error"] <= 1e-9
    assert s["final_speed"] <= 1e-9
    assert s["learned_seconds"] > 0
    assert s["start"] == [-0.5, -1.2]
    assert s["goal"] == [0.4, -1.5]


def test_plan_with_a_model_refine_all_and_rich_output(runner, online_model_dir):
    res = runner.invoke(app, ["plan", "--model", str(online_model_dir), "--refine-all", *MOVE])
    assert res.exit_code == 0, res.output
    assert "refined" in res.stdout
    assert "converged" in res.stdout
    js = runner.invoke(
        app, ["plan", "--model", str(online_model_dir), "--refine-all", "--json", *MOVE]
    )
    s = json.loads(js.stdout)
    assert s["stage"] == "refined"
    assert s["status"] == "converged"
    assert s["n_inner"] > 0
    assert s["cost"] <= s["learned_cost"] * (1 + 1e-9)


def test_plan_pairs_with_a_model_writes_samples_and_the_move_table(
    runner, online_model_dir, tmp_path
):
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("x0,y0,xT,yT\n-0.5,-1.2,0.4,-1.5\n0.1,-0.8,0.3,-1.6\n0.7,-0.9,-0.7,-1.6\n")
    out = tmp_path / "moves.parquet"
    res = runner.invoke(
        app,
        [
            "plan",
            "--model",
            str(online_model_dir),
            "--pairs",
            str(pairs),
            "--no-refine",
            "--out",
            str(out),
            "--plot",
            str(tmp_path / "p.png"),
        ],
    )
    assert res.exit_code == 0, res.output
    table = pq.read_table(out)
    assert table.column_names == SAMPLE_COLUMNS
    ids = table.column("traj_id").to_numpy()
    N = Config().problem.N
    np.testing.assert_array_equal(ids, np.repeat(np.arange(3), N))
    meta = table.schema.metadata
    rows = json.loads(meta[b"pkmpipe.moves"])
    assert [r["traj_id"] for r in rows] == [0, 1, 2]
    for r, (_x0, _y0) in zip(rows, [(-0.5, -1.2), (0.1, -0.8), (0.7, -0.9)], strict=True):
        assert r["stage"] == "learned"
        assert r["status"] == "feasible"
        assert set(r) >= {
            "cost",
            "worst_violation",
            "final_position_error",
            "final_speed",
            "learned_seconds",
        }
    x = table.column("x").to_numpy().reshape(3, N)
    np.testing.assert_allclose(x[:, 0], [-0.5, 0.1, 0.7])
    csv = (tmp_path / "moves.moves.csv").read_text().splitlines()
    assert csv[0].startswith("traj_id,stage,status")
    assert len(csv) == 4
    assert (tmp_path / "p.png").read_bytes().startswith(b"\x89PNG")


def test_plan_pairs_without_a_model_uses_ald(runner, tmp_path):
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("x0,y0,xT,yT\n-0.3,-1.2,0.0,-1.3\n")
    res = runner.invoke(app, ["plan", "--pairs", str(pairs), "--json"])
    assert res.exit_code == 0, res.output
    (s,) = json.loads(res.stdout)
    assert s["stage"] == "ald"
    assert s["status"] == "converged"


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--set", "limits.v_max=0.3"], ["another machine or problem", "limits.v_max: 0.2 -> 0.3"]),
        (["--passage", "0 -1.4"], ["--passage"]),
        (["--start", "0.9", "-1.2"], ["start = (0.9, -1.2) is outside the workspace"]),
        (["--start", "0", "-1", "--goal", "0", "-1"], ["start = goal = (0.0, -1.0)", "coincide"]),
        (["--set", "machine.kind=five_bar"], ["machine.kind: biglide -> five_bar"]),
        (["--no-refine", "--refine-all"], ["contradict"]),
    ],
)
def test_plan_with_a_model_bad_input_is_a_one_line_error(runner, online_model_dir, args, fragments):
    res = runner.invoke(app, ["plan", "--model", str(online_model_dir), *args])
    one_line_error(res, *fragments)


def test_plan_with_a_model_of_another_machine_names_the_kind_only(runner, online_model_dir):
    """Not the 20 keys in which two machines' sections differ: the kind, in one short line."""
    res = runner.invoke(
        app, ["plan", "--model", str(online_model_dir), "--set", "machine.kind=stewart"]
    )
    one_line_error(res, "machine.kind: biglide -> stewart")
    assert len(res.stderr) < 300, res.stderr


def _copy_model(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_plan_refuses_an_edited_proposal_description(runner, online_model_dir, tmp_path):
    """``proposal.json`` holds the other files' hashes and its own: an edit (here the limits
    the planner would plan to, 25x the speed) is refused, and nothing is written."""
    model = _copy_model(online_model_dir, tmp_path / "model")
    path = model / "proposal" / "proposal.json"
    doc = json.loads(path.read_text())
    doc["config"]["limits"]["v_max"] = 5.0
    path.write_text(json.dumps(doc))
    out = tmp_path / "out"
    res = runner.invoke(app, ["plan", "--model", str(model), "--out", str(out / "x.parquet")])
    one_line_error(res, "proposal.json does not match its own content hash", "pkm train --force")
    assert not out.exists()


def test_plan_refuses_an_old_description_its_stage_manifest_disowns(
    runner, online_model_dir, tmp_path
):
    """A description without its own hash (written before it existed) is checked against the
    train stage's manifest beside it, when there is one."""
    from pkmpipe.artifacts import DESCRIPTION_HASH, sha256_bytes

    model = _copy_model(online_model_dir, tmp_path / "model")
    path = model / "proposal" / "proposal.json"
    doc = json.loads(path.read_text())
    del doc[DESCRIPTION_HASH]
    path.write_text(json.dumps(doc))
    good = sha256_bytes(path.read_bytes())
    manifest = {"outputs": {"proposal/proposal.json": {"sha256": good, "bytes": 1}}}
    (model / "manifest.json").write_text(json.dumps(manifest))
    res = runner.invoke(app, ["plan", "--model", str(model), "--no-refine", "--json"])
    assert res.exit_code in (0, 1), res.output
    assert "does not match" not in res.stderr, res.output
    manifest["outputs"]["proposal/proposal.json"]["sha256"] = "0" * 64
    (model / "manifest.json").write_text(json.dumps(manifest))
    res = runner.invoke(app, ["plan", "--model", str(model)])
    one_line_error(res, "proposal.json does not match the SHA-256", "manifest.json")


def test_plan_model_folder_is_checked_first(runner, tmp_path):
    one_line_error(
        runner.invoke(app, ["plan", "--model", str(tmp_path / "nope")]),
        "--model",
        "nope: no such directory",
    )
    (tmp_path / "f").write_text("x")
    one_line_error(
        runner.invoke(app, ["plan", "--model", str(tmp_path / "f")]), "--model", "f: is a file"
    )


def test_plan_model_pairs_rows_are_checked_before_planning(runner, online_model_dir, tmp_path):
    """A learned planner needs two distinct poses per move: a start equal to its goal is named
    by its row, and so is a duplicate; --pairs with --start is refused."""
    out = tmp_path / "out"
    pairs = tmp_path / "p.csv"
    pairs.write_text("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0,-1,0,-1\n")
    args = ["plan", "--model", str(online_model_dir), "--out", str(out / "x.parquet")]
    one_line_error(
        runner.invoke(app, [*args, "--pairs", str(pairs)]), "row 2: start and goal coincide (0, -1)"
    )
    pairs.write_text("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0,-1,0.3,-1.5\n")
    one_line_error(
        runner.invoke(app, [*args, "--pairs", str(pairs)]), "rows 1 and 2 are the same move"
    )
    one_line_error(
        runner.invoke(app, [*args, "--pairs", str(pairs), "--start", "0", "-1"]),
        "--pairs",
        "--start",
        "not both",
    )
    assert not out.exists()


def test_plan_bad_pairs_file_and_model_folder(runner, online_model_dir, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("x0,y0,xT\n0,-1,0.2\n")
    one_line_error(
        runner.invoke(app, ["plan", "--model", str(online_model_dir), "--pairs", str(bad)]),
        "missing column(s) yT",
    )
    worse = tmp_path / "worse.csv"
    worse.write_text("x0,y0,xT,yT\n0,-1,0.2,abc\n")
    one_line_error(
        runner.invoke(app, ["plan", "--model", str(online_model_dir), "--pairs", str(worse)]),
        "row 1, column yT",
        "'abc' is not a number",
    )
    one_line_error(runner.invoke(app, ["plan", "--model", str(tmp_path)]), "no proposal models")
    one_line_error(runner.invoke(app, ["plan", "--no-refine"]), "need --model")


# --- --passage X Y (SPEC §9) and the output files ----------------------------------------------


def test_join_passages_reads_both_spellings() -> None:
    from cli.common import join_poses as join_passages

    assert join_passages(["--passage", "0", "-1.4", "--passage", "0.4 -1.1", "--json"]) == [
        "--passage",
        "0 -1.4",
        "--passage",
        "0.4 -1.1",
        "--json",
    ]
    assert join_passages(["--passage=0", "-1.4"]) == ["--passage=0 -1.4"]
    assert join_passages(["--passage", "0.1", "--json"]) == ["--passage", "0.1", "--json"]
    assert join_passages(["--", "--passage", "0", "-1"]) == ["--", "--passage", "0", "-1"]


def test_passage_x_y_as_spec_writes_it_and_quoted(runner, monkeypatch):
    """Both spellings, repeatable, give the same problem (same imposed points, in order)."""
    import pkmpipe.ald
    from pkmpipe.ald import solve as real

    seen = []

    def spy(problem):
        seen.append((problem.passages, problem.passage_indices))
        return real(problem)

    monkeypatch.setattr(pkmpipe.ald, "solve", spy)
    common = ["plan", "--json", "--set", "problem.N=12"]
    spec = runner.invoke(app, [*common, "--passage", "0", "-1.4", "--passage", "0.4", "-1.1"])
    quoted = runner.invoke(app, [*common, "--passage", "0 -1.4", "--passage=0.4 -1.1"])
    assert "No such option" not in spec.output
    for result in (spec, quoted):
        assert "Traceback" not in result.output
        assert result.exit_code in (0, 1), result.output
        assert len(json.loads(result.stdout)["passage_errors"]) == 2
    assert seen[0] == seen[1]
    assert seen[0][0] == ((0.0, -1.4), (0.4, -1.1))


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--out", "x.csv"], ["--out x.csv", "written as PARQUET", ".parquet"]),
        (["--plot", "x.xyz"], ["--plot x.xyz", "written as PNG", ".png"]),
        (["--out", "."], ["--out .", ".parquet"]),
    ],
)
def test_output_extensions_are_checked_before_planning(
    runner, monkeypatch, tmp_path, args, fragments
):
    import pkmpipe.ald

    def never(problem):
        raise AssertionError("planned before checking the output files")

    monkeypatch.setattr(pkmpipe.ald, "solve", never)
    monkeypatch.chdir(tmp_path)
    one_line_error(runner.invoke(app, ["plan", *args]), *fragments)
    assert list(tmp_path.iterdir()) == []


def test_output_that_is_a_directory_is_refused(runner, tmp_path):
    (tmp_path / "x.parquet").mkdir()
    one_line_error(
        runner.invoke(app, ["plan", "--out", str(tmp_path / "x.parquet")]),
        "is a directory; give a file name",
    )
