"""The ``cluster`` and ``train`` stages (SPEC §7, §9): artifacts, manifests, stage discipline.

The data set is synthetic but has the real schema (:data:`SAMPLES_SCHEMA`,
:data:`TRAJECTORIES_SCHEMA`) and a ``generate`` manifest written with the real
:func:`write_manifest`: smooth rest-to-rest paths between random pairs, forces and periods
smooth functions of the state and the goal, a few trajectories that did not converge (wild
values, or NaN) that the stages must leave out. Solving real trajectories would cost seconds
each; the stages only read the tables.

One test runs the real ``pkm generate`` (8 trajectories, ``N = 10``, a few seconds) and the
two stages on its output, for both input sets.

Independent checks: the reported RMS is recomputed here from the saved model and the Parquet
files (pyarrow, a join written here); the number of rules against
:class:`SubtractiveClustering` run here on the normalized joint data.
"""

from __future__ import annotations

import json
import math
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.main import app
from pkmpipe import OnlinePlanner
from pkmpipe.artifacts import atomic_write_table, read_manifest, sha256_file, write_manifest
from pkmpipe.config import Config
from pkmpipe.dataset.schema import SAMPLES_SCHEMA, trajectories_table
from pkmpipe.exceptions import ArtifactError, DataError
from pkmpipe.fuzzy.stages import load_training_data, run_cluster, run_train
from pkmpipe.fuzzy.subclust import SubtractiveClustering

runner = CliRunner()


@pytest.fixture(autouse=True)
def wide_console(monkeypatch: pytest.MonkeyPatch) -> None:
    """Tables and messages on one line each (the runner's terminal is 80 columns)."""
    from cli import common

    monkeypatch.setattr(common.console, "_width", 400)


N = 10
N_TRAJ = 30
EPOCHS = 4
BAD = {3: "max_iter", 7: "infeasible", 11: "error"}  # not converged: left out
SETTINGS = [f"train.epochs={EPOCHS}"]


def _split(i: int) -> str:
    return "test" if i % 10 == 1 else "check" if i % 10 == 2 else "train"


def write_dataset(run_dir: Path, seed: int = 0, config: Config | None = None) -> Config:
    """A synthetic DIR/dataset with the real schema and a `generate` manifest."""
    config = config or Config()
    rng = np.random.default_rng(seed)
    ws = config.workspace
    samples: list[pa.Table] = []
    rows = []
    for i in range(N_TRAJ):
        x0, xT = rng.uniform(ws.x_min, ws.x_max, 2)
        y0, yT = rng.uniform(ws.y_min, ws.y_max, 2)
        dist = math.hypot(xT - x0, yT - y0)
        tf = 2.0 + 8.0 * dist
        h = np.full(N, tf / N) * (1.0 + 0.2 * np.sin(np.arange(N) + i))
        t = np.concatenate([[0.0], np.cumsum(h)[:-1]]) / h.sum()
        s = 3 * t**2 - 2 * t**3
        sd = (6 * t - 6 * t**2) / h.sum()
        x, y = x0 + (xT - x0) * s, y0 + (yT - y0) * s
        xd, yd = (xT - x0) * sd, (yT - y0) * sd
        tau1 = 300.0 * np.tanh(3.0 * (xT - x)) + 500.0 * xd
        tau2 = 400.0 * np.tanh(3.0 * (yT - y)) + 300.0 * yd + 50.0 * x
        status = BAD.get(i, "converged")
        if status != "converged":
            tau1 = tau1 + 1e4  # garbage that must not reach the stages
        cols = {name: np.zeros(N) for name in SAMPLES_SCHEMA.names[3:]}
        cols.update(t=t * h.sum(), x=x, y=y, xd=xd, yd=yd, tau1=tau1, tau2=tau2, h=h)
        if status == "error":
            cols = {k: np.full(N, np.nan) for k in cols}
        samples.append(
            pa.Table.from_pydict(
                {
                    "traj_id": np.full(N, i, np.int32),
                    "k": np.arange(N, dtype=np.int16),
                    "split": [_split(i)] * N,
                    **cols,
                },
                schema=SAMPLES_SCHEMA,
            )
        )
        rows.append(
            {
                "traj_id": i,
                "split": _split(i),
                "x0": x0,
                "y0": y0,
                "xT": xT,
                "yT": yT,
                "status": status,
                "cost": 1.0,
                "cost_energy": 0.1,
                "cost_kinetic": 0.2,
                "cost_time": tf,
                "tf": tf,
                "max_violation": 0.0,
                "n_outer": 5,
                "n_inner": 20,
            }
        )
    out = run_dir / "dataset"
    atomic_write_table(pa.concat_tables(samples), out / "samples.parquet")
    atomic_write_table(trajectories_table(rows, Config().machine), out / "trajectories.parquet")
    write_manifest(
        out,
        "generate",
        config,
        {},
        ["samples.parquet", "trajectories.parquet"],
        seed=config.dataset.seed,
    )
    return config


@pytest.fixture
def run_dir(tmp_path: Path) -> Path:
    write_dataset(tmp_path)
    return tmp_path


def cfg(*extra: str) -> Config:
    return Config().with_overrides([*SETTINGS, *extra])


def invoke(command: str, run_dir: Path, *args: str) -> tuple[int, str]:
    settings = [a for s in SETTINGS for a in ("--set", s)]
    res = runner.invoke(app, [command, "--run-dir", str(run_dir), *settings, *args])
    return res.exit_code, res.output


def independent_data(run_dir: Path, goal: bool) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Inputs and outputs per split, read and joined here with pyarrow (converged only)."""
    s = pq.read_table(run_dir / "dataset" / "samples.parquet").to_pylist()
    t = {
        r["traj_id"]: r
        for r in pq.read_table(run_dir / "dataset" / "trajectories.parquet").to_pylist()
    }
    out: dict[str, tuple[list[list[float]], list[list[float]]]] = {
        sp: ([], []) for sp in ("train", "test", "check")
    }
    for r in s:
        tr = t[r["traj_id"]]
        if tr["status"] != "converged":
            continue
        x = [r["x"], r["y"], r["xd"], r["yd"]] + ([tr["xT"], tr["yT"]] if goal else [])
        out[r["split"]][0].append(x)
        out[r["split"]][1].append([r["tau1"], r["tau2"], r["h"]])
    return {sp: (np.array(X), np.array(Y)) for sp, (X, Y) in out.items()}


# --- the data ---------------------------------------------------------------------------------


def test_load_training_data_splits_filters_and_joins_the_goal(run_dir: Path) -> None:
    state = load_training_data(run_dir, cfg())
    goal = load_training_data(run_dir, cfg("train.inputs=state+goal"))
    assert state.input_names == ("x", "y", "xd", "yd")
    assert goal.input_names == ("x", "y", "xd", "yd", "xT", "yT")
    ref = independent_data(run_dir, goal=True)
    for split in ("train", "test", "check"):
        np.testing.assert_array_equal(goal.splits[split].X, ref[split][0])
        np.testing.assert_array_equal(goal.splits[split].Y, ref[split][1])
        np.testing.assert_array_equal(state.splits[split].X, ref[split][0][:, :4])
    kept = {int(i) for sp in state.splits.values() for i in sp.traj_id}
    assert kept == set(range(N_TRAJ)) - set(BAD)
    assert state.n_trajectories["excluded"] == len(BAD)
    assert state.train.n + state.test.n + state.check.n == (N_TRAJ - len(BAD)) * N
    assert np.all(state.train.Y[:, 0] < 1e4)  # the garbage of the max_iter trajectory is out
    assert set(state.dataset_hashes) == {"dataset/samples.parquet", "dataset/trajectories.parquet"}


def test_load_training_data_rejects_a_table_without_a_column(run_dir: Path) -> None:
    path = run_dir / "dataset" / "samples.parquet"
    table = pq.read_table(path).drop(["yd"])
    atomic_write_table(table, path)
    write_manifest(
        run_dir / "dataset", "generate", Config(), {}, ["samples.parquet", "trajectories.parquet"]
    )
    with pytest.raises(DataError, match="lacks the columns yd"):
        load_training_data(run_dir, cfg())


# --- cluster ----------------------------------------------------------------------------------


def test_cluster_writes_artifacts_and_manifest(run_dir: Path) -> None:
    config = cfg()
    res = run_cluster(run_dir, config)
    out = run_dir / "clusters"
    assert not res.skipped
    assert res.reasons == ("first build",)
    man = read_manifest(out)
    assert man["stage"] == "cluster"
    assert man["config_hash"] == config.hash()
    for name in ("samples.parquet", "trajectories.parquet"):
        assert man["inputs"][f"dataset/{name}"] == sha256_file(run_dir / "dataset" / name)
    assert set(man["outputs"]) == {"clusters.npz", "clusters.json"}
    for name, entry in man["outputs"].items():
        assert entry["sha256"] == sha256_file(out / name)
    assert man["extra"]["params"]["cluster"]["radius"] == 0.9

    # the npz holds plain arrays only (no pickle) and agrees with clusters.json
    with np.load(out / "clusters.npz", allow_pickle=False) as f:
        arrays = {k: f[k] for k in f.files}
    desc = json.loads((out / "clusters.json").read_text())
    assert desc["columns"] == ["x", "y", "xd", "yd", "tau1", "tau2", "h"]
    assert desc["n_rules"] == res.n_rules == arrays["centers"].shape[0] >= 1
    assert desc["parameters"] == {
        "radius": 0.9,
        "squash_factor": 0.5,
        "accept_ratio": 1.0,
        "reject_ratio": 0.7,
        "block_size": config.cluster.block_size,
    }

    # cross-check: bounds are the training split's, centres are training rows, same rules as
    # subtractive clustering run here on the normalized joint training data
    ref = independent_data(run_dir, goal=False)["train"]
    Z = np.hstack(ref)
    np.testing.assert_array_equal(arrays["bounds"], np.stack([Z.min(0), Z.max(0)]))
    Zn = (Z - Z.min(0)) / (Z.max(0) - Z.min(0))
    sc = SubtractiveClustering(
        radius=0.9, squash_factor=0.5, accept_ratio=1.0, reject_ratio=0.7
    ).fit(Zn)
    np.testing.assert_allclose(arrays["centers"], sc.centers_, atol=1e-12)
    np.testing.assert_allclose(arrays["centers_physical"], Z[sc.center_indices_], rtol=1e-12)
    np.testing.assert_allclose(arrays["sigmas"], 0.9 / math.sqrt(8.0))
    # deterministic bytes: rebuilding gives the same file (train then stays up to date)
    before = sha256_file(out / "clusters.npz")
    run_cluster(run_dir, config, force=True)
    assert sha256_file(out / "clusters.npz") == before
    with zipfile.ZipFile(out / "clusters.npz") as zf:
        assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in zf.infolist())


def test_cluster_cli_prints_rules_and_centres(run_dir: Path) -> None:
    code, out = invoke("cluster", run_dir)
    assert code == 0, out
    n_rules = json.loads((run_dir / "clusters" / "clusters.json").read_text())["n_rules"]
    assert f"{n_rules} rules from" in out
    assert "cluster centres (physical units)" in out
    assert "tau1 (N)" in out
    assert "sigma" in out


@pytest.mark.parametrize("frame", ["offset", "absolute"])
def test_cluster_state_goal_clusters_nine_dimensions(run_dir: Path, frame: str) -> None:
    res = run_cluster(run_dir, cfg("train.inputs=state+goal", f"train.goal_frame={frame}"))
    goal = ("xT-x", "yT-y") if frame == "offset" else ("xT", "yT")
    assert res.columns == ("x", "y", "xd", "yd", *goal, "tau1", "tau2", "h")
    assert res.centers.shape[1] == 9
    assert res.n_inputs == 6
    # clustered in the model's features: the bounds are those of the goal offset (absolute)
    X = independent_data(run_dir, goal=True)["train"][0]
    F = X.copy()
    if frame == "offset":
        F[:, 4:] -= X[:, :2]
    np.testing.assert_allclose(res.bounds[:, :6], [F.min(0), F.max(0)], rtol=1e-12)
    rules = SubtractiveClustering(bounds=np.stack([np.zeros(9), np.ones(9)])).fit(
        (np.hstack([F, independent_data(run_dir, goal=True)["train"][1]]) - res.bounds[0])
        / (res.bounds[1] - res.bounds[0])
    )
    assert res.n_rules == rules.n_clusters_
    assert json.loads((run_dir / "clusters" / "clusters.json").read_text())["goal_frame"] == frame


def test_goal_frame_change_refuses_train_and_does_not_touch_state_clusters(run_dir: Path) -> None:
    run_cluster(run_dir, cfg("train.inputs=state+goal"))
    with pytest.raises(ArtifactError, match=r"goal_frame.*pkm cluster"):
        run_train(run_dir, cfg("train.inputs=state+goal", "train.goal_frame=absolute"))
    run_cluster(run_dir, cfg())
    # the frame has no meaning without a goal: state clusters stay up to date
    assert run_cluster(run_dir, cfg("train.goal_frame=absolute")).skipped


# --- train ------------------------------------------------------------------------------------


@pytest.mark.parametrize("inputs", ["state", "state+goal"])
def test_cli_end_to_end_model_predicts_and_rms_is_reproduced(run_dir: Path, inputs: str) -> None:
    code, out = invoke("cluster", run_dir, "--set", f"train.inputs={inputs}")
    assert code == 0, out
    code, out = invoke("train", run_dir, "--set", f"train.inputs={inputs}")
    assert code == 0, out
    assert "NeFuMOP RMS error per split" in out
    model_dir = run_dir / "model"
    man = read_manifest(model_dir)
    assert man["stage"] == "train"
    assert man["inputs"]["clusters/clusters.npz"] == sha256_file(
        run_dir / "clusters" / "clusters.npz"
    )
    assert man["inputs"]["dataset/samples.parquet"] == sha256_file(
        run_dir / "dataset" / "samples.parquet"
    )
    assert set(man["outputs"]) == {"params.npz", "model.json", "history.json", "metrics.json"}

    planner = OnlinePlanner.load(model_dir)
    d = 6 if inputs == "state+goal" else 4
    ref = independent_data(run_dir, goal=d == 6)
    P = planner.predict(ref["test"][0])
    assert P.shape == (len(ref["test"][0]), 3)
    assert np.all(np.isfinite(P))
    with pytest.raises(DataError, match=f"takes \\(n, {d}\\)"):
        planner.predict(np.zeros((2, 10 - d)))

    # the RMS the stage reports, recomputed from the saved model and the Parquet files
    metrics = json.loads((model_dir / "metrics.json").read_text())
    Ytr = ref["train"][1]
    span = Ytr.max(0) - Ytr.min(0)
    for split, (X, Y) in ref.items():
        err = planner.predict(X) - Y
        assert metrics[split]["n"] == len(X)
        np.testing.assert_allclose(
            [metrics[split]["physical"][o] for o in ("tau1", "tau2", "h")],
            np.sqrt(np.mean(err**2, axis=0)),
            rtol=1e-9,
        )
        np.testing.assert_allclose(
            metrics[split]["normalized"]["all"], np.sqrt(np.mean((err / span) ** 2)), rtol=1e-9
        )
        assert f"{metrics[split]['normalized']['all']:.4g}" in out

    # history: EPOCHS rows at most; the kept epoch has the lowest checking RMS
    hist = json.loads((model_dir / "history.json").read_text())
    rows = np.array(hist["rows"], dtype=float)
    assert 1 <= len(rows) <= EPOCHS
    assert hist["best_epoch"] == int(rows[np.argmin(rows[:, 2]), 0])


def test_train_sugeno_and_result_matches_saved_files(run_dir: Path) -> None:
    config = cfg("train.consequent=sugeno")
    run_cluster(run_dir, config)
    seen: list[int] = []
    res = run_train(run_dir, config, callback=lambda e, tr, ch, lam: seen.append(e))
    assert seen == list(range(1, res.n_epochs + 1))
    assert res.planner.consequent == "sugeno"
    loaded = OnlinePlanner.load(run_dir / "model")
    X = load_training_data(run_dir, config).check.X
    np.testing.assert_allclose(loaded.predict(X), res.planner.predict(X), rtol=1e-12)
    again = run_train(run_dir, config)
    assert again.skipped
    assert again.metrics == json.loads((run_dir / "model" / "metrics.json").read_text())
    np.testing.assert_array_equal(again.history, res.history)


# --- stage discipline -------------------------------------------------------------------------


def test_missing_dataset_is_one_line_naming_pkm_generate(tmp_path: Path) -> None:
    for command in ("cluster", "train"):
        code, out = invoke(command, tmp_path)
        assert code == 1
        lines = out.strip().splitlines()
        assert len(lines) == 1, out
        assert "dataset not found: run `pkm generate` first" in lines[0]


def test_missing_clusters_is_one_line_naming_pkm_cluster(run_dir: Path) -> None:
    code, out = invoke("train", run_dir)
    assert code == 1
    assert len(out.strip().splitlines()) == 1, out
    assert "clusters not found: run `pkm cluster` first" in out


def test_without_checking_rows_train_says_so_and_selects_nothing(tmp_path: Path) -> None:
    config = Config().with_overrides([*SETTINGS, "dataset.test_fraction=0.2"])
    write_dataset(tmp_path, config=config)
    t = pq.read_table(tmp_path / "dataset" / "trajectories.parquet").to_pandas()
    t.loc[t.split == "check", "split"] = "test"  # no checking split at all
    s = pq.read_table(tmp_path / "dataset" / "samples.parquet").to_pandas()
    s.loc[s.split == "check", "split"] = "test"
    atomic_write_table(
        pa.Table.from_pandas(s, schema=SAMPLES_SCHEMA, preserve_index=False),
        tmp_path / "dataset" / "samples.parquet",
    )
    atomic_write_table(
        trajectories_table(t.to_dict("records"), config.machine),
        tmp_path / "dataset" / "trajectories.parquet",
    )
    write_manifest(
        tmp_path / "dataset", "generate", config, {}, ["samples.parquet", "trajectories.parquet"]
    )
    sets = ["--set", "dataset.test_fraction=0.2"]
    assert invoke("cluster", tmp_path, *sets)[0] == 0
    code, out = invoke("train", tmp_path, *sets)
    assert code == 0, out
    assert "lowest checking RMS" not in out
    assert f"no checking rows, so no epoch selected: kept the final epoch, {EPOCHS}" in out
    hist = json.loads((tmp_path / "model" / "history.json").read_text())
    assert hist["best_epoch"] == hist["n_epochs"] == EPOCHS


KILLED_TRAIN = """
import pathlib, sys, time
from pkmpipe.config import Config
from pkmpipe.fuzzy.stages import run_train

marker, pause = pathlib.Path(sys.argv[2]), int(sys.argv[3])
real = pathlib.Path.replace
done = []


def slow(self, target):  # every atomic write ends in a replace: widen the window to kill in
    marker.write_text(str(len(done)))
    time.sleep(0.05)
    out = real(self, target)
    done.append(target)
    marker.write_text(str(len(done)))
    time.sleep(60 if len(done) == pause else 0.05)
    return out


pathlib.Path.replace = slow
run_train(sys.argv[1], Config().with_overrides(sys.argv[4:]), force=True)
"""


def test_train_killed_at_random_points_never_leaves_a_trusted_mix(tmp_path: Path) -> None:
    """SIGKILL at random points of `train` (before and while it writes DIR/model), then the
    public API: the model loads as the old or the new one exactly, or is refused; the next
    run recovers."""
    old, new = [*SETTINGS, "train.ridge=1e-4"], [*SETTINGS, "train.ridge=3e-2"]
    base = tmp_path / "base"
    write_dataset(base)
    run_cluster(base, cfg())
    X = independent_data(base, goal=False)["test"][0]
    expected = {}
    for name, settings in (("old", old), ("new", new)):
        ref = tmp_path / f"ref-{name}"
        shutil.copytree(base, ref)
        run_train(ref, Config().with_overrides(settings))
        expected[name] = OnlinePlanner.load(ref / "model").predict(X, extrapolate="ignore")
    assert not np.array_equal(expected["old"], expected["new"])
    run_train(base, Config().with_overrides(old))

    rng = np.random.default_rng(14)
    outcomes = []
    # 0: killed while it imports and trains; 1: right after params.npz, before model.json
    # (the case); then at random points of the five writes
    for i in range(6):
        run = tmp_path / f"kill-{i}"
        shutil.copytree(base, run)
        marker = tmp_path / f"writing-{i}"
        pause = 1 if i == 1 else 0
        proc = subprocess.Popen(
            [sys.executable, "-c", KILLED_TRAIN, str(run), str(marker), str(pause), *new]
        )
        try:
            deadline = time.monotonic() + 120
            if i == 0:
                time.sleep(0.3)
            else:
                while not (marker.exists() and marker.read_text() == str(pause)):
                    assert proc.poll() is None, "train ended before it wrote anything"
                    assert time.monotonic() < deadline
                    time.sleep(0.005)
                if i > 1:
                    time.sleep(rng.uniform(0.0, 0.55))
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.kill()
            proc.wait()
        refusal = ""
        try:
            got = OnlinePlanner.load(run / "model").predict(X, extrapolate="ignore")
        except ArtifactError as e:
            refusal = str(e)
        if refusal:
            assert "half-written" in refusal or "missing" in refusal, refusal
            outcomes.append("refused")
        else:
            match = [k for k, v in expected.items() if np.array_equal(got, v)]
            assert match, "a model that is neither the old nor the new one was accepted"
            outcomes.append(match[0])
        result = run_train(run, Config().with_overrides(new))
        # an interrupted stage is never up to date; only one killed after its manifest is
        assert not result.skipped or outcomes[-1] == "new"
        np.testing.assert_array_equal(
            result.planner.predict(X, extrapolate="ignore"), expected["new"]
        )
    assert outcomes[:2] == ["old", "refused"], outcomes


def test_up_to_date_is_skipped_and_force_rebuilds(run_dir: Path) -> None:
    assert invoke("cluster", run_dir)[0] == 0
    assert invoke("train", run_dir)[0] == 0
    files = {p: p.read_bytes() for p in (run_dir / "model").iterdir()}
    stamps = {p: p.stat().st_mtime_ns for p in files}

    for command in ("cluster", "train"):
        code, out = invoke(command, run_dir)
        assert code == 0, out
        assert "up to date" in out, out
    assert all(p.stat().st_mtime_ns == stamps[p] for p in files)  # nothing was rewritten

    code, out = invoke("train", run_dir, "--force")
    assert code == 0, out
    assert "built (--force)" in out, out
    assert read_manifest(run_dir / "model")["extra"]["n_epochs"] >= 1
    # a parameter that does not shape the clusters rebuilds the model only
    code, out = invoke("cluster", run_dir, "--set", "train.epochs=2")
    assert "up to date" in out, out
    code, out = invoke("train", run_dir, "--set", "train.epochs=2")
    assert code == 0, out
    assert "train.epochs: 4 -> 2" in out, out


def test_dataset_change_makes_clusters_stale_then_rebuilds(run_dir: Path) -> None:
    assert invoke("cluster", run_dir)[0] == 0
    assert invoke("train", run_dir)[0] == 0
    write_dataset(run_dir, seed=1)  # a new data set, with its own manifest

    code, out = invoke("train", run_dir)
    assert code == 1
    assert len(out.strip().splitlines()) == 1, out
    assert "clusters is stale" in out
    assert "dataset/samples.parquet changed" in out
    assert out.strip().endswith("run `pkm cluster` first")

    code, out = invoke("cluster", run_dir)
    assert code == 0, out
    assert "built (dataset/samples.parquet changed" in out, out
    code, out = invoke("train", run_dir)
    assert code == 0, out
    assert "clusters/clusters.npz changed" in out, out
    assert invoke("train", run_dir)[1].count("up to date") == 1


def test_cluster_parameters_or_inputs_changed_refuse_train_and_rebuild_cluster(
    run_dir: Path,
) -> None:
    run_cluster(run_dir, cfg())
    with pytest.raises(ArtifactError, match=r"train\.inputs: state -> state\+goal.*pkm cluster"):
        run_train(run_dir, cfg("train.inputs=state+goal"))
    with pytest.raises(ArtifactError, match=r"cluster\.radius: 0\.9 -> 0\.6"):
        run_train(run_dir, cfg("cluster.radius=0.6"))
    res = run_cluster(run_dir, cfg("cluster.radius=0.6"))
    assert res.reasons == ("cluster.radius: 0.9 -> 0.6",)


def test_damaged_outputs_upstream_and_own(run_dir: Path) -> None:
    run_cluster(run_dir, cfg())
    run_train(run_dir, cfg())
    # own output changed: rebuilt, saying which
    (run_dir / "model" / "metrics.json").write_text("{}")
    res = run_train(run_dir, cfg())
    assert res.reasons == ("metrics.json missing or changed",)
    # an upstream file edited behind its manifest: refused, naming the command to rerun
    (run_dir / "clusters" / "clusters.json").write_text("{}")
    with pytest.raises(
        ArtifactError, match=r"clusters\.json missing or changed.*pkm cluster --force"
    ):
        run_train(run_dir, cfg())
    assert run_cluster(run_dir, cfg()).reasons == ("clusters.json missing or changed",)


def test_interrupted_rebuild_is_not_up_to_date(run_dir: Path) -> None:
    run_cluster(run_dir, cfg())
    (run_dir / "clusters" / "manifest.json").unlink()  # as _begin_rebuild leaves it
    res = run_cluster(run_dir, cfg())
    assert not res.skipped
    assert res.reasons == ("no manifest.json (interrupted?)",)


# --- on a real data set -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real data set: `pkm generate` with 8 trajectories of N = 10 (a few seconds)."""
    run_dir = tmp_path_factory.mktemp("generated")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "cli.main",
            "generate",
            "--n-trajectories",
            "8",
            "--run-dir",
            str(run_dir),
            "--set",
            "problem.N=10",
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return run_dir


def test_real_generate_then_cluster_and_train_both_inputs(generated: Path) -> None:
    statuses = pq.read_table(generated / "dataset" / "trajectories.parquet").column("status")
    assert "converged" in statuses.to_pylist()
    for inputs in ("state", "state+goal"):
        code, out = invoke(
            "cluster", generated, "--set", f"train.inputs={inputs}", "--set", "problem.N=10"
        )
        assert code == 0, out
        code, out = invoke(
            "train", generated, "--set", f"train.inputs={inputs}", "--set", "problem.N=10"
        )
        assert code == 0, out
        planner = OnlinePlanner.load(generated / "model")
        d = 6 if inputs == "state+goal" else 4
        assert planner.input_names == ("x", "y", "xd", "yd", "xT", "yT")[:d]
        ref = independent_data(generated, goal=d == 6)
        metrics = json.loads((generated / "model" / "metrics.json").read_text())
        span = ref["train"][1].max(0) - ref["train"][1].min(0)
        for split, (X, Y) in ref.items():
            assert metrics[split]["n"] == len(X)
            if not len(X):
                continue
            P = planner.predict(X, extrapolate="ignore")
            assert P.shape == (len(X), 3)
            np.testing.assert_allclose(
                metrics[split]["normalized"]["all"],
                np.sqrt(np.mean(((P - Y) / span) ** 2)),
                rtol=1e-9,
            )
    # the clusters are now those of state+goal: a state model cannot be trained from them
    code, out = invoke("train", generated, "--set", "problem.N=10")
    assert code == 1
    assert "train.inputs: state+goal -> state" in out
    # a configuration of another problem than the data set's is refused, as by `pkm evaluate`
    for command in ("cluster", "train"):
        code, out = invoke(command, generated)
        assert code == 1
        assert (
            f"was generated for another problem (problem.N: 10 -> 20): pass the same "
            f"settings to `pkm {command}`" in out
        )
