"""The ``generate`` stage with the real ALD solver (SPEC §6, §9; issue #3).

Small and truncated on purpose: 6 trajectories of N = 6 periods, at most 2 outer × 10 inner
iterations (every trajectory ends ``max_iter``: a status like any other, recorded as data), in
chunks of 2 (``solver.batch_size = 2``), so that a test solves in well under a second. What is
checked is the stage: tables and their bytes across workers, backends and interruptions,
manifests, refusals, failure paths, the CLI.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli.main import app
from pkmpipe.artifacts import ArtifactWarning, check_upstream, read_manifest, sha256_file
from pkmpipe.config import Config
from pkmpipe.dataset.generate import GenerateReport, _workers, default_jobs, generate_dataset
from pkmpipe.dataset.pairs import draw_pairs, split_labels
from pkmpipe.dataset.schema import (
    SAMPLES_SCHEMA,
    STATUSES,
    TIMINGS_SCHEMA,
    TRAJECTORIES_SCHEMA,
)
from pkmpipe.exceptions import ArtifactError, ConfigError, DataError
from pkmpipe.ocp.problem import make_problem

N = 6
N_TRAJ = 6
FAST = [
    f"problem.N={N}",
    "solver.max_outer=2",
    "solver.max_inner=10",
    "solver.batch_size=2",
    f"dataset.n_trajectories={N_TRAJ}",
]
DATA = ("samples.parquet", "trajectories.parquet")
runner = CliRunner()


def fast_config(*extra: str) -> Config:
    return Config().with_overrides([*FAST, *extra])


def data_bytes(run_dir: Path) -> dict[str, bytes]:
    return {name: (run_dir / "dataset" / name).read_bytes() for name in DATA}


def stats(paths: list[Path]) -> list[tuple[int, int]]:
    return [(p.stat().st_ino, p.stat().st_mtime_ns) for p in paths]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One uninterrupted run, in-process (``--jobs 1``): the bytes every other run must give."""
    run_dir = tmp_path_factory.mktemp("reference")
    report = generate_dataset(fast_config(), run_dir, jobs=1)
    assert not report.up_to_date
    assert report.planned == N_TRAJ
    assert report.reused == 0
    return run_dir


@pytest.fixture
def copy(reference: Path, tmp_path: Path) -> Path:
    shutil.copytree(reference, tmp_path / "run")
    return tmp_path / "run"


# --- tables and manifest -----------------------------------------------------------------------


def test_tables_have_the_spec_schema_and_content(reference: Path) -> None:
    out = reference / "dataset"
    samples = pq.read_table(out / "samples.parquet")
    trajs = pq.read_table(out / "trajectories.parquet")
    timings = pq.read_table(out / "timings.parquet")
    assert samples.schema.remove_metadata().equals(SAMPLES_SCHEMA)
    assert trajs.schema.remove_metadata().equals(TRAJECTORIES_SCHEMA)
    assert timings.schema.remove_metadata().equals(TIMINGS_SCHEMA)
    assert samples.num_rows == N_TRAJ * N
    assert trajs.num_rows == N_TRAJ == timings.num_rows
    s = samples.to_pandas()
    assert list(zip(s.traj_id, s.k, strict=True)) == [
        (i, k) for i in range(N_TRAJ) for k in range(N)
    ]
    t = trajs.to_pandas()
    assert t.traj_id.tolist() == list(range(N_TRAJ))
    cfg = fast_config()
    np.testing.assert_array_equal(
        t[["x0", "y0", "xT", "yT"]].to_numpy(), draw_pairs(N_TRAJ, cfg.dataset.seed, cfg.workspace)
    )
    assert t.split.tolist() == split_labels(N_TRAJ, cfg.dataset.seed).tolist()
    # one split per trajectory, the same in both tables
    assert s.groupby("traj_id").split.nunique().eq(1).all()
    assert (s.groupby("traj_id").split.first() == t.set_index("traj_id").split).all()
    assert set(t.status) <= set(STATUSES)
    # samples start at the pair, times add up to tf
    first = s[s.k == 0].set_index("traj_id")
    np.testing.assert_array_equal(first.x, t.x0)
    np.testing.assert_array_equal(first.t, 0.0)
    np.testing.assert_allclose(s.groupby("traj_id").h.sum(), t.tf, rtol=1e-12)
    assert (timings.column("solve_seconds").to_numpy() > 0).all()
    # metadata: configuration, hash, seed, pairs hash; no wall-clock in the data files
    kv = pq.read_schema(out / "samples.parquet").metadata
    assert json.loads(kv[b"pkmpipe.config"]) == cfg.to_dict()
    assert kv[b"pkmpipe.config_hash"].decode() == cfg.hash()
    assert kv[b"pkmpipe.seed"].decode() == str(cfg.dataset.seed)
    assert b"created" not in b"".join(kv.keys())
    # readable by pandas directly
    assert list(pd.read_parquet(out / "samples.parquet").columns) == SAMPLES_SCHEMA.names


def test_manifest(reference: Path) -> None:
    out = reference / "dataset"
    m = read_manifest(out)
    cfg = fast_config()
    assert m["stage"] == "generate"
    assert m["config_hash"] == cfg.hash()
    assert m["config"] == cfg.to_dict()
    assert m["seed"] == cfg.dataset.seed
    assert set(m["outputs"]) == {"samples.parquet", "trajectories.parquet", "timings.parquet"}
    for name, entry in m["outputs"].items():
        assert entry["sha256"] == sha256_file(out / name)
    assert m["outputs"]["samples.parquet"]["rows"] == N_TRAJ * N
    assert m["outputs"]["trajectories.parquet"]["rows"] == N_TRAJ
    extra = m["extra"]
    assert m["inputs"] == {"pairs": extra["pairs"]["hash"]}
    assert sum(extra["status_counts"].values()) == N_TRAJ
    assert set(extra["status_counts"]) == set(STATUSES)
    assert extra["chunks"] == {"count": 3, "size": 2}
    assert extra["solve_seconds"]["max"] >= extra["solve_seconds"]["median"] > 0
    assert sum(extra["active_constraints"].values()) > 0
    assert {"numpy", "torch", "pyarrow", "pkmpipe"} <= set(m["versions"])


# --- determinism -------------------------------------------------------------------------------


def test_two_loky_workers_give_identical_bytes(reference: Path, tmp_path: Path) -> None:
    report = generate_dataset(fast_config(), tmp_path, jobs=2, backend="loky")
    assert report.planned == N_TRAJ
    assert data_bytes(tmp_path) == data_bytes(reference)
    assert report.summary["run"]["jobs"] == 2
    assert report.summary["run"]["workers"] == min(2, default_jobs())


def test_the_workers_used_are_recorded_and_shown() -> None:
    """At most one worker per chunk to plan and per core; a scheduler's cluster its own."""
    cores = default_jobs()
    assert _workers("loky", 1000, None, 3) == min(3, cores)
    assert _workers("loky", 1000, None, 0) == 0
    assert _workers("dask", 1, None, 5) == 1
    assert _workers("dask", 4, "tcp://x:1", 5) == 4  # replaced by the cluster's, once connected
    run = {
        "jobs": 1000,
        "workers": 2,
        "backend": "loky",
        "scheduler": None,
        "planned": 6,
        "reused": 0,
        "replanned_parts": [],
        "wall_seconds": 1.0,
    }
    summary = {
        "n_trajectories": 6,
        "n_samples": 36,
        "run": run,
        "status_counts": {"converged": 6},
        "solve_seconds": {"median": 0.1, "max": 0.2, "total": 0.6},
        "cost_range": None,
        "travel_time_range": None,
        "active_constraints": {},
    }
    from rich.console import Console

    from cli.generate import _summary_table

    console = Console(width=300, record=True)
    console.print(_summary_table(GenerateReport(Path("d"), False, summary)))
    text = console.export_text()
    assert (
        "on 2 loky worker(s) (--jobs 1000: at most one worker per chunk to plan and per core)"
        in text
    )
    run.update(jobs=1, workers=1)
    console.print(_summary_table(GenerateReport(Path("d"), False, summary)))
    assert "1.0 s in this process" in console.export_text()


@pytest.mark.slow
def test_dask_local_cluster_gives_identical_bytes(reference: Path, tmp_path: Path) -> None:
    """The stage's own LocalCluster: 2 single-threaded worker processes, started and closed
    (slow: about 15 s of worker start-up on two cores)."""
    report = generate_dataset(fast_config(), tmp_path, jobs=2, backend="dask")
    assert report.summary["run"]["backend"] == "dask"
    assert data_bytes(tmp_path) == data_bytes(reference)


def test_dask_scheduler_address(reference: Path, tmp_path: Path) -> None:
    """``--scheduler ADDR``: an external dask cluster, here of 2 workers on threads of this
    process (``processes=False``: worker processes take ~15 s to start on two cores)."""
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        generate_dataset(
            fast_config(), tmp_path, backend="dask", scheduler=cluster.scheduler_address
        )
        assert data_bytes(tmp_path) == data_bytes(reference)
        assert cluster.scheduler_address  # the stage closed its client, not the cluster


def test_cli_gives_identical_bytes_and_records_options(reference: Path, tmp_path: Path) -> None:
    sets = [a for s in FAST if not s.startswith("dataset.") for a in ("--set", s)]
    result = runner.invoke(
        app,
        [
            "generate",
            "--n-trajectories",
            str(N_TRAJ),
            "--seed",
            str(Config().dataset.seed),
            "--jobs",
            "1",
            "--run-dir",
            str(tmp_path),
            *sets,
        ],
    )
    assert result.exit_code == 0, result.output
    assert data_bytes(tmp_path) == data_bytes(reference)
    assert "max_iter" in result.stdout
    assert "active constraints" in result.stdout
    assert read_manifest(tmp_path / "dataset")["config"]["dataset"]["n_trajectories"] == N_TRAJ


@pytest.mark.filterwarnings("ignore::pkmpipe.exceptions.ConvergenceWarning")
def test_batch_composition_changes_results_at_round_off_only() -> None:
    """A trajectory solved alone or among others: the same status, equal to round-off."""
    from pkmpipe.ald import solve_batch

    cfg = fast_config("solver.batch_size=4")
    problems = [make_problem(cfg, p[:2], p[2:]) for p in draw_pairs(4, 2024, cfg.workspace)]
    batch = solve_batch(problems)
    for j in (0, 3):
        alone = solve_batch([problems[j]])[0]
        assert alone.status == batch[j].status
        assert (alone.n_outer, alone.n_inner) == (batch[j].n_outer, batch[j].n_inner)
        a, b = alone.trajectory, batch[j].trajectory
        for name in ("h", "v", "X", "Xd", "tau_start", "tau_end", "kappa"):
            np.testing.assert_allclose(
                getattr(a, name), getattr(b, name), rtol=1e-9, atol=1e-9, err_msg=name
            )


@pytest.mark.xfail(
    reason="solve_batch is not bit-for-bit independent of the batch "
    "composition (reported to the ALD author); the stage therefore cuts chunks "
    "from the configuration alone",
    strict=True,
)
@pytest.mark.filterwarnings("ignore::pkmpipe.exceptions.ConvergenceWarning")
def test_batch_composition_is_bit_identical() -> None:
    from pkmpipe.ald import solve_batch

    cfg = fast_config("solver.batch_size=4")
    problems = [make_problem(cfg, p[:2], p[2:]) for p in draw_pairs(4, 2024, cfg.workspace)]
    batch = solve_batch(problems)
    for j in range(4):
        a, b = solve_batch([problems[j]])[0].trajectory, batch[j].trajectory
        for name in ("h", "v", "tau_start", "tau_end"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::pkmpipe.exceptions.ConvergenceWarning")
def test_batch_composition_keeps_status_and_iterations_at_default_tolerances() -> None:
    """Default tolerances, N = 6: a trajectory alone and in a batch of three (one of them
    infeasible) stop with the same status after the same iterations, equal to round-off.
    (An earlier ALD flipped pair 0 from converged in the batch to max_iter alone.)"""
    from pkmpipe.ald import solve_batch

    cfg = Config().with_overrides(["problem.N=6"])
    problems = [make_problem(cfg, p[:2], p[2:]) for p in draw_pairs(3, 2024, cfg.workspace)]
    batch = solve_batch(problems)
    for j in range(3):
        alone = solve_batch([problems[j]])[0]
        assert (alone.status, alone.n_outer, alone.n_inner) == (
            batch[j].status,
            batch[j].n_outer,
            batch[j].n_inner,
        )
        for name in ("h", "v", "tau_start", "tau_end"):
            np.testing.assert_allclose(
                getattr(alone.trajectory, name),
                getattr(batch[j].trajectory, name),
                rtol=1e-8,
                atol=1e-6,
                err_msg=name,
            )


# --- resume ------------------------------------------------------------------------------------

KILLED_RUN = textwrap.dedent(
    """
    import sys, time
    from pkmpipe.config import Config
    from pkmpipe.dataset.generate import generate_dataset

    def slow(done, total):
        if done:  # the first part is on disk: give the parent time to kill us
            time.sleep(120)

    generate_dataset(Config().with_overrides(sys.argv[2:]), sys.argv[1], jobs=1, progress=slow)
    """
)


def test_resume_after_sigkill_reuses_parts_and_gives_identical_bytes(
    reference: Path, tmp_path: Path
) -> None:
    parts = tmp_path / "dataset" / "parts"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_RUN, str(tmp_path), *FAST])
    try:
        deadline = time.monotonic() + 120
        while not (parts / "part-00000.json").exists():
            assert proc.poll() is None, "the generation ended before it could be interrupted"
            assert time.monotonic() < deadline
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert not (tmp_path / "dataset" / "manifest.json").exists()
    assert not (tmp_path / "dataset" / "samples.parquet").exists()
    finished = sorted(parts.glob("part-00000.*"))
    assert len(finished) == 2
    assert not (parts / "part-00002.json").exists()
    before = stats(finished)
    report = generate_dataset(fast_config(), tmp_path, jobs=1)
    assert (report.reused, report.planned) == (2, N_TRAJ - 2)
    assert stats(finished) == before  # the finished part was not planned again
    assert data_bytes(tmp_path) == data_bytes(reference)


def test_ctrl_c_keeps_finished_parts_and_no_final_table(reference: Path, tmp_path: Path) -> None:
    def interrupt(done: int, total: int) -> None:
        if done >= 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        generate_dataset(fast_config(), tmp_path, jobs=1, progress=interrupt)
    out = tmp_path / "dataset"
    assert sorted(p.name for p in out.iterdir()) == ["parts"]
    assert len(list((out / "parts").glob("part-*.json"))) == 2
    report = generate_dataset(fast_config(), tmp_path, jobs=1)
    assert (report.reused, report.planned) == (4, 2)
    assert data_bytes(tmp_path) == data_bytes(reference)


def test_corrupted_and_foreign_parts_are_detected_warned_and_replanned(
    reference: Path, copy: Path
) -> None:
    out = copy / "dataset"
    (out / "manifest.json").unlink()  # as if interrupted before the end
    part1 = out / "parts" / "part-00001.parquet"
    data = bytearray(part1.read_bytes())
    data[len(data) // 2] ^= 0xFF
    part1.write_bytes(bytes(data))
    side2 = out / "parts" / "part-00002.json"
    record = json.loads(side2.read_text())
    record["config_hash"] = "0123456789abcdef"
    side2.write_text(json.dumps(record))
    kept = stats(sorted((out / "parts").glob("part-00000.*")))
    with pytest.warns(ArtifactWarning) as caught:
        report = generate_dataset(fast_config(), copy, jobs=1)
    messages = " | ".join(str(w.message) for w in caught)
    assert "part-00001: part-00001.parquet does not match its hash (corrupted)" in messages
    assert "part-00002: it was made with config_hash = '0123456789abcdef'" in messages
    assert report.replaced == ("part-00001", "part-00002")
    assert (report.reused, report.planned) == (2, 4)
    assert stats(sorted((out / "parts").glob("part-00000.*"))) == kept
    assert data_bytes(copy) == data_bytes(reference)


def test_a_removed_final_table_is_rebuilt_from_the_parts(reference: Path, copy: Path) -> None:
    (copy / "dataset" / "samples.parquet").unlink()
    report = generate_dataset(fast_config(), copy, jobs=1)
    assert (report.reused, report.planned) == (N_TRAJ, 0)
    assert data_bytes(copy) == data_bytes(reference)


def test_rerun_is_up_to_date_and_plans_nothing(copy: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The up-to-date path by what it does (its speed is measured in bench.generate): no chunk
    planned, no worker started, no file touched."""
    import pkmpipe.dataset.generate as gen

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the up-to-date path planned or started workers")

    monkeypatch.setattr(gen, "plan_chunk", refuse)
    monkeypatch.setattr(gen, "_executor", refuse)
    files = sorted((copy / "dataset").rglob("*"))
    before = stats(files)
    result = runner.invoke(
        app,
        [
            "generate",
            "--run-dir",
            str(copy),
            "--jobs",
            "1",
            *[a for s in FAST for a in ("--set", s)],
        ],
    )
    assert result.exit_code == 0, result.output
    assert "up to date" in result.stdout
    assert stats(files) == before
    assert sorted((copy / "dataset").rglob("*")) == files


# --- refusals and failures ---------------------------------------------------------------------


def test_a_different_configuration_is_refused_naming_the_keys(copy: Path) -> None:
    with pytest.raises(ArtifactError, match=r"problem\.N: 6 -> 5.*use --force"):
        generate_dataset(fast_config("problem.N=5"), copy, jobs=1)
    result = runner.invoke(
        app,
        [
            "generate",
            "--run-dir",
            str(copy),
            "--seed",
            "1",
            *[a for s in FAST for a in ("--set", s)],
        ],
    )
    assert result.exit_code == 1
    assert result.stderr.count("\n") == 1
    assert "Traceback" not in result.stderr
    assert "dataset.seed: 2024 -> 1" in result.stderr
    assert "input pairs" in result.stderr
    assert read_manifest(copy / "dataset")["config"]["problem"]["N"] == N  # untouched


def test_later_stages_settings_leave_the_data_set_up_to_date(copy: Path) -> None:
    files = sorted((copy / "dataset").rglob("*"))
    before = stats(files)
    late = [
        "cluster.radius=0.45",
        "train.epochs=7",
        "train.inputs=state+goal",
        "evaluate.perturbation=0.1",
    ]
    result = runner.invoke(
        app,
        [
            "generate",
            "--run-dir",
            str(copy),
            "--jobs",
            "1",
            *[a for s in (*FAST, *late) for a in ("--set", s)],
        ],
    )
    assert result.exit_code == 0, result.output
    assert "up to date" in result.stdout
    assert stats(files) == before


def test_force_replaces_a_different_data_set(copy: Path, tmp_path: Path) -> None:
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("x0,y0,xT,yT\n-0.5,-1.2,0.5,-1.5\n0.1,-0.8,-0.3,-1.6\n")
    args = [
        "generate",
        "--run-dir",
        str(copy),
        "--pairs",
        str(pairs),
        "--jobs",
        "1",
        *[a for s in FAST for a in ("--set", s)],
    ]
    refused = runner.invoke(app, args)
    assert refused.exit_code == 1
    assert "dataset.n_trajectories: 6 -> 2" in refused.stderr
    result = runner.invoke(app, [*args, "--force"])
    assert result.exit_code == 0, result.output
    t = pq.read_table(copy / "dataset" / "trajectories.parquet").to_pandas()
    np.testing.assert_array_equal(
        t[["x0", "y0", "xT", "yT"]].to_numpy(), [[-0.5, -1.2, 0.5, -1.5], [0.1, -0.8, -0.3, -1.6]]
    )
    assert sorted(p.name for p in (copy / "dataset" / "parts").iterdir()) == [
        "part-00000.json",
        "part-00000.parquet",
    ]
    assert read_manifest(copy / "dataset")["extra"]["pairs"]["source"] == str(pairs)


def test_a_solver_exception_is_an_error_row(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = fast_config()
    bad_x0 = float(draw_pairs(N_TRAJ, cfg.dataset.seed, cfg.workspace)[3, 0])
    (tmp_path / "flaky_solver.py").write_text(
        textwrap.dedent(f"""
        from pkmpipe.ald import solve_batch as real

        def solve_batch(problems):
            if any(p.start[0] == {bad_x0!r} for p in problems):
                raise RuntimeError("solver crashed")
            return real(problems)
    """)
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    report = generate_dataset(cfg, tmp_path / "run", jobs=1, solver="flaky_solver:solve_batch")
    assert report.summary["status_counts"]["error"] == 1
    assert report.summary["errors"] == {"3": "RuntimeError: solver crashed"}
    out = tmp_path / "run" / "dataset"
    t = pq.read_table(out / "trajectories.parquet").to_pandas()
    assert t.status[3] == "error"
    assert np.isnan(t.cost[3])
    assert t.n_outer[3] == 0
    assert (t.status.drop(3) != "error").all()  # its chunk partner was solved alone
    s = pq.read_table(out / "samples.parquet").to_pandas()
    assert len(s) == N_TRAJ * N
    assert s[s.traj_id == 3].drop(columns=["traj_id", "k", "split"]).isna().all().all()
    assert not s[s.traj_id != 3].x.isna().any()
    # its part (NaN figures in the sidecar) is valid on a resume: reused, same bytes
    before = data_bytes(tmp_path / "run")
    (out / "manifest.json").unlink()
    again = generate_dataset(cfg, tmp_path / "run", jobs=1, solver="flaky_solver:solve_batch")
    assert (again.reused, again.planned) == (N_TRAJ, 0)
    assert data_bytes(tmp_path / "run") == before


def test_option_errors() -> None:
    with pytest.raises(ConfigError, match="--scheduler tcp://x:1 needs --backend dask"):
        generate_dataset(fast_config(), "unused", scheduler="tcp://x:1")
    with pytest.raises(ConfigError, match="--jobs 0 is not allowed"):
        generate_dataset(fast_config(), "unused", jobs=0)


def test_missing_dask_gives_the_install_hint(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "dask.distributed", None)  # import fails
    with pytest.raises(ConfigError, match=r'pip install "pkmpipe\[dask\]"'):
        generate_dataset(fast_config(), tmp_path, backend="dask", jobs=1)


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("x0,y0,xT\n0,-1,0\n", ["missing column(s) yT"]),
        (
            "x0,y0,xT,yT\n0,-1,0.3,-1.5\n0.2,-1,zero,-1.5\n",
            ["row 2, column xT", "value 'zero' is not a number", "[-0.8, 0.8]"],
        ),
        ("x0,y0,xT,yT\n0,NaN,0.3,-1.5\n", ["row 1, column y0", "missing (NaN)", "[-1.72, -0.72]"]),
        (
            "x0,y0,xT,yT\n0,-1,0.3,-0.5\n",
            ["row 1, column yT", "value -0.5 is outside the workspace", "yT in [-1.72, -0.72] m"],
        ),
    ],
)
def test_cli_pairs_validation_is_one_line(tmp_path: Path, text: str, fragments: list[str]) -> None:
    pairs = tmp_path / "pairs.csv"
    pairs.write_text(text)
    result = runner.invoke(app, ["generate", "--pairs", str(pairs), "--run-dir", str(tmp_path)])
    assert result.exit_code == 1, result.output
    err = result.stderr
    assert result.stdout == ""
    assert "Traceback" not in err
    assert err.startswith("error: "), err
    assert err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    assert not (tmp_path / "dataset").exists()


def test_cli_n_trajectories_and_pairs_exclude_each_other(tmp_path: Path) -> None:
    pairs = tmp_path / "pairs.csv"
    pairs.write_text("x0,y0,xT,yT\n0,-1,0.3,-1.5\n")
    result = runner.invoke(
        app,
        ["generate", "--pairs", str(pairs), "--n-trajectories", "3", "--run-dir", str(tmp_path)],
    )
    assert result.exit_code == 1
    assert "--n-trajectories and --pairs exclude each other" in result.stderr


def test_parts_are_arrow_tables_with_the_samples_schema(reference: Path) -> None:
    part = pq.read_table(reference / "dataset" / "parts" / "part-00001.parquet")
    assert part.schema.remove_metadata().equals(SAMPLES_SCHEMA)
    assert part.column("traj_id").to_pylist() == [2] * N + [3] * N
    assert isinstance(part, pa.Table)
    assert os.access(reference / "dataset" / "parts" / "part-00001.json", os.R_OK)


# --- one writer; workers die with their command --------------------------------------------------

HOLDING_RUN = textwrap.dedent(
    """
    import sys, time
    from pkmpipe.config import Config
    from pkmpipe.dataset.generate import generate_dataset

    def slow(done, total):
        time.sleep(1.0)  # a slow writer: the lock is held throughout

    generate_dataset(Config().with_overrides(sys.argv[2:]), sys.argv[1], jobs=1, progress=slow)
    """
)


def test_two_writer_processes_never_mix_and_the_second_is_refused_or_waits(
    reference: Path, tmp_path: Path
) -> None:
    """Two real processes into one run-dir (the issue's corruption: another seed, --force)."""
    first = subprocess.Popen([sys.executable, "-c", HOLDING_RUN, str(tmp_path), *FAST])
    cli = [
        sys.executable,
        "-m",
        "cli.main",
        "generate",
        "--run-dir",
        str(tmp_path),
        "--jobs",
        "1",
        *[a for s in FAST for a in ("--set", s)],
        "--seed",
        "5",
        "--force",
    ]
    try:
        lock = tmp_path / ".dataset.lock"
        deadline = time.monotonic() + 120
        while not (lock.is_file() and lock.read_text().strip()):
            assert first.poll() is None, "the first writer ended before the second started"
            assert time.monotonic() < deadline
            time.sleep(0.05)
        refused = subprocess.run(cli, capture_output=True, text=True, timeout=120)
        assert first.poll() is None, "the refusal must come while the first writer runs"
        assert refused.returncode == 1
        assert refused.stderr.count("\n") == 1, refused.stderr
        assert f"dataset is being written by `pkm generate` (PID {first.pid}, " in refused.stderr
        assert "--wait" in refused.stderr
        waited = subprocess.run([*cli, "--wait"], capture_output=True, text=True, timeout=300)
        assert first.wait(timeout=120) == 0
    finally:
        first.kill()
        first.wait()
    assert waited.returncode == 0, waited.stderr
    # one consistent data set, the second writer's: tables, parts and manifest agree
    manifest = check_upstream(tmp_path, "dataset", "pkm generate")
    assert manifest["seed"] == 5
    for name in DATA:
        meta = pq.read_schema(tmp_path / "dataset" / name).metadata
        assert meta[b"pkmpipe.seed"] == b"5"
    t = pq.read_table(tmp_path / "dataset" / "trajectories.parquet").to_pandas()
    np.testing.assert_array_equal(
        t[["x0", "y0", "xT", "yT"]].to_numpy(), draw_pairs(N_TRAJ, 5, Config().workspace)
    )
    assert data_bytes(tmp_path) != data_bytes(reference)


SLEEPY = """
import time

def solve_batch(problems):
    time.sleep(120)
"""


def test_loky_workers_exit_when_generate_is_killed(tmp_path: Path) -> None:
    (tmp_path / "sleepy_solver.py").write_text(SLEEPY)
    code = (
        "import sys\nfrom pkmpipe.config import Config\nfrom pkmpipe.dataset.generate import"
        " generate_dataset\ngenerate_dataset(Config().with_overrides(sys.argv[2:]), sys.argv[1],"
        " jobs=2, solver='sleepy_solver:solve_batch')\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    if default_jobs() < 2:
        pytest.skip("one core: the stage plans in its own process")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "run"), *FAST], env=env)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while len(workers) < 2:
            assert proc.poll() is None
            assert time.monotonic() < deadline, "no workers started"
            time.sleep(0.1)
            workers = [c for c in _children(proc.pid) if "loky" in _cmdline(c)]
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10
        while any(_running(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [w for w in workers if _running(w)], "loky workers outlived their parent"
    finally:
        proc.kill()
        proc.wait()
        for w in workers:
            if _running(w):
                os.kill(w, signal.SIGKILL)


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and _stat(int(entry.name))[1:2] == [str(pid)]:
            out.append(int(entry.name))
    return out


def _stat(pid: int) -> list[str]:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[:2]
    except (OSError, IndexError):
        return []


def _running(pid: int) -> bool:
    state = _stat(pid)
    return bool(state) and state[0] != "Z"


def _cmdline(pid: int) -> str:
    try:
        return (Path("/proc") / str(pid) / "cmdline").read_bytes().decode(errors="replace")
    except OSError:
        return ""


def test_pairs_given_as_an_array_are_checked_like_a_file(tmp_path: Path) -> None:
    pairs = np.array([[0.0, -1.0, 0.3, -1.5], [0.1, -1.1, 0.4, -1.6], [0.0, -1.0, 0.3, -1.5]])
    with pytest.raises(DataError, match=r"pairs: rows 1 and 3 are the same move"):
        generate_dataset(fast_config(), tmp_path, pairs=pairs)
    with pytest.raises(
        DataError,
        match=r"row 2: start and goal are 0 m apart, closer than "
        r"dataset\.min_distance = 0\.2 m",
    ):
        generate_dataset(fast_config(), tmp_path, pairs=[[0, -1, 0.3, -1.5], [0, -1, 0, -1]])
    assert not any(tmp_path.iterdir())  # refused before anything was written
