"""Artifacts: content hashes, atomic writes, deterministic Parquet, manifests, upstream checks."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pkmpipe import artifacts
from pkmpipe.artifacts import (
    atomic_write_bytes,
    atomic_write_table,
    atomic_write_text,
    begin_stage,
    check_upstream,
    config_differences,
    damaged_outputs,
    is_up_to_date,
    lock_holder,
    manifest_differences,
    package_versions,
    read_manifest,
    read_output,
    read_output_table,
    sha256_file,
    stage_lock,
    table_metadata,
    upstream_ready,
    write_manifest,
)
from pkmpipe.config import Config
from pkmpipe.exceptions import ArtifactError, DataError, StageLockedError


def test_sha256_file_is_the_content_hash(tmp_path: Path) -> None:
    path = tmp_path / "f.bin"
    path.write_bytes(b"abc")
    assert sha256_file(path) == (
        "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    )  # FIPS 180-2 vector
    data = os.urandom(3 << 20)  # several read blocks
    path.write_bytes(data)
    assert sha256_file(path) == hashlib.sha256(data).hexdigest()


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "out.txt"
    atomic_write_text(path, "one")
    atomic_write_text(path, "two")
    assert path.read_text() == "two"
    assert [p.name for p in path.parent.iterdir()] == ["out.txt"]


def test_atomic_write_interrupted_keeps_the_old_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "out.bin"
    atomic_write_bytes(path, b"old")

    def boom(fd: int) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(artifacts.os, "fsync", boom)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_bytes(path, b"new content, never complete")
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def table(n: int = 50) -> pa.Table:
    rng = np.random.default_rng(0)
    return pa.table(
        {
            "traj_id": pa.array(np.arange(n) // 5, pa.int32()),
            "split": pa.array(["train", "test"] * (n // 2), pa.string()),
            "x": rng.standard_normal(n),
        }
    )


def test_atomic_write_table_is_deterministic_and_carries_metadata(tmp_path: Path) -> None:
    t = table()
    meta = table_metadata("generate", Config(), 2024, {"pairs": "abc"})
    h1 = atomic_write_table(t, tmp_path / "a.parquet", meta)
    # the same values in another chunk layout, written again later: the same bytes
    chunked = pa.concat_tables([t.slice(0, 7), t.slice(7, 30), t.slice(37)])
    h2 = atomic_write_table(chunked, tmp_path / "b.parquet", meta)
    assert h1 == h2 == sha256_file(tmp_path / "a.parquet")
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()
    kv = pq.read_schema(tmp_path / "a.parquet").metadata
    assert kv[b"pkmpipe.config_hash"].decode() == Config().hash()
    assert kv[b"pkmpipe.seed"] == b"2024"
    assert json.loads(kv[b"pkmpipe.config"]) == Config().to_dict()
    assert json.loads(kv[b"pkmpipe.inputs"]) == {"pairs": "abc"}
    md = pq.ParquetFile(tmp_path / "a.parquet").metadata
    assert md.num_row_groups == 1
    assert md.row_group(0).column(2).statistics is None  # nothing run-dependent
    df = pd.read_parquet(tmp_path / "a.parquet")
    assert list(df.columns) == ["traj_id", "split", "x"]
    np.testing.assert_array_equal(df["x"].to_numpy(), t.column("x").to_numpy())


def test_package_versions_read_without_importing() -> None:
    v = package_versions()
    assert v["numpy"] == np.__version__
    assert v["pyarrow"] == pa.__version__
    assert "pkmpipe" in v
    assert "torch" in v


def stage(tmp_path: Path, config: Config | None = None) -> Path:
    out = tmp_path / "dataset"
    atomic_write_table(table(), out / "t.parquet")
    atomic_write_text(out / "notes.txt", "hello")
    write_manifest(
        out,
        "generate",
        config or Config(),
        {"pairs": "p1"},
        ["t.parquet", "notes.txt"],
        {"rows": 50},
        seed=3,
    )
    return out


def test_manifest_records_config_inputs_outputs(tmp_path: Path) -> None:
    out = stage(tmp_path)
    m = read_manifest(out)
    assert m["stage"] == "generate"
    assert m["config_hash"] == Config().hash()
    assert m["config"] == Config().to_dict()
    assert m["seed"] == 3
    assert m["inputs"] == {"pairs": "p1"}
    assert m["outputs"]["t.parquet"] == {
        "sha256": sha256_file(out / "t.parquet"),
        "bytes": (out / "t.parquet").stat().st_size,
        "rows": 50,
    }
    assert "rows" not in m["outputs"]["notes.txt"]
    assert m["extra"] == {"rows": 50}
    assert m["versions"] == package_versions()
    assert "created" in m


def test_is_up_to_date(tmp_path: Path) -> None:
    out = stage(tmp_path)
    h = Config().hash()
    assert is_up_to_date(out, h, {"pairs": "p1"})
    assert not is_up_to_date(out, "0" * 16, {"pairs": "p1"})
    assert not is_up_to_date(out, h, {"pairs": "p2"})
    assert not is_up_to_date(tmp_path / "absent", h, {"pairs": "p1"})
    (out / "notes.txt").write_text("changed")
    assert not is_up_to_date(out, h, {"pairs": "p1"})
    assert damaged_outputs(out, read_manifest(out)) == ["notes.txt"]


def test_differences_name_the_keys(tmp_path: Path) -> None:
    out = stage(tmp_path)
    new = Config().with_overrides(["problem.N=12", "cost.w_t=0.5"])
    diffs = manifest_differences(read_manifest(out), new, {"pairs": "p2"})
    assert diffs == ["cost.w_t: 1.0 -> 0.5", "problem.N: 20 -> 12", "input pairs: p1 -> p2"]
    assert manifest_differences(read_manifest(out), Config(), {"pairs": "p1"}) == []
    assert config_differences({"a": {"x": 1}}, {"a": {"x": 1, "y": 2}}) == ["a.y: <absent> -> 2"]


def test_check_upstream(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match=r"dataset not found: run `pkm generate` first"):
        check_upstream(tmp_path, "dataset", "pkm generate")
    out = stage(tmp_path)
    assert check_upstream(tmp_path, "dataset", "pkm generate")["stage"] == "generate"
    (out / "t.parquet").unlink()
    with pytest.raises(
        ArtifactError, match=r"t.parquet missing or changed .* `pkm generate --force`"
    ):
        check_upstream(tmp_path, "dataset", "pkm generate")


def test_read_manifest_errors(tmp_path: Path) -> None:
    with pytest.raises(ArtifactError, match=r"manifest\.json not found"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{not json")
    with pytest.raises(ArtifactError, match="not a readable manifest"):
        read_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("[]")
    with pytest.raises(ArtifactError, match="not a pkmpipe manifest"):
        read_manifest(tmp_path)


# --- one writer per stage; readers that never use a mix -----------------------------------------

HOLD = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from pkmpipe.artifacts import stage_lock

    with stage_lock(Path(sys.argv[1]), "pkm generate"):
        Path(sys.argv[2]).write_text("held")
        time.sleep(120)
    """
)


def hold_lock(directory: Path, tmp_path: Path) -> subprocess.Popen[bytes]:
    """Another process holding the stage's lock (until killed)."""
    flag = tmp_path / "held"
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(directory), str(flag)])
    deadline = time.monotonic() + 60
    while not flag.exists():
        assert proc.poll() is None
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return proc


def test_a_second_writer_is_refused_naming_the_holder_and_the_lock_dies_with_it(
    tmp_path: Path,
) -> None:
    out = tmp_path / "run" / "dataset"
    proc = hold_lock(out, tmp_path)
    try:
        with pytest.raises(StageLockedError) as caught, stage_lock(out, "pkm generate"):
            pass
        message = str(caught.value)
        assert message.startswith(f"{out} is being written by `pkm generate` (PID {proc.pid}, ")
        assert "pass --wait" in message
        assert lock_holder(out) is not None
        assert f"PID {proc.pid}" in str(lock_holder(out))
        # a reader that finds no manifest names the writer instead of "run pkm generate"
        with pytest.raises(ArtifactError, match=rf"being written by .*PID {proc.pid}"):
            check_upstream(tmp_path / "run", "dataset", "pkm generate")
    finally:
        proc.kill()  # SIGKILL: no handler runs, the kernel releases the lock
        proc.wait()
    assert lock_holder(out) is None
    with stage_lock(out, "pkm generate"):
        assert f"PID {os.getpid()}" in str(lock_holder(out))
    assert lock_holder(out) is None
    assert not out.exists()  # the lock lives beside the folder: it creates nothing in it


def test_wait_blocks_until_the_holder_ends(tmp_path: Path) -> None:
    out = tmp_path / "model"
    proc = hold_lock(out, tmp_path)
    killer = threading.Timer(1.0, proc.kill)
    killer.start()
    try:
        t0 = time.monotonic()
        with stage_lock(out, "pkm train", wait=True):
            assert time.monotonic() - t0 > 0.9  # only once the holder is gone (killed at 1 s)
            assert proc.wait(timeout=10) == -9
    finally:
        killer.cancel()
        proc.kill()
        proc.wait()


def test_a_reader_with_wait_waits_for_the_writer_of_its_inputs(tmp_path: Path) -> None:
    run = tmp_path / "run"
    upstream_ready(run, [], wait=True)  # nothing to wait for
    proc = hold_lock(run / "dataset", tmp_path)
    with pytest.raises(ArtifactError, match=rf"dataset is being written by .*PID {proc.pid}"):
        upstream_ready(run, [("dataset", "pkm generate")])

    def publish_then_exit() -> None:
        stage(run)
        proc.kill()

    timer = threading.Timer(1.0, publish_then_exit)
    timer.start()
    try:
        t0 = time.monotonic()
        upstream_ready(run, [("dataset", "pkm generate")], wait=True)
        assert time.monotonic() - t0 > 0.9
        assert proc.wait(timeout=10) == -9
        assert (run / "dataset" / "manifest.json").is_file()
    finally:
        timer.cancel()
        proc.kill()
        proc.wait()


def test_readers_check_every_byte_they_parse_against_the_manifest(tmp_path: Path) -> None:
    out = stage(tmp_path)
    manifest = check_upstream(tmp_path, "dataset", "pkm generate")
    assert read_output(out, manifest, "notes.txt", "pkm generate") == b"hello"
    assert read_output_table(out, manifest, "t.parquet", "pkm generate", ["x"]).column_names == [
        "x"
    ]
    # a writer replaces a file after the reader took the manifest: the reader refuses the mix
    atomic_write_text(out / "notes.txt", "another run")
    with pytest.raises(
        ArtifactError,
        match=r"notes\.txt does not match its hash in manifest\.json"
        r" \(changed since `pkm generate` wrote it\)",
    ):
        read_output(out, manifest, "notes.txt", "pkm generate")
    with pytest.raises(ArtifactError, match=r"does not list other\.txt"):
        read_output(out, manifest, "other.txt", "pkm generate")
    with pytest.raises(DataError, match=r"t\.parquet lacks the columns nope"):
        read_output_table(out, manifest, "t.parquet", "pkm generate", ["x", "nope"])


def test_begin_stage_unpublishes_first(tmp_path: Path) -> None:
    out = stage(tmp_path)
    assert is_up_to_date(out, Config().hash(), {"pairs": "p1"})
    begin_stage(out)
    assert not (out / "manifest.json").exists()
    assert not is_up_to_date(out, Config().hash(), {"pairs": "p1"})
    assert (out / "t.parquet").exists()  # outputs stay until replaced


@pytest.mark.parametrize(
    ("error", "where"),
    [(errno.ENOSPC, "write"), (errno.EACCES, "mkstemp"), (errno.EISDIR, "replace")],
)
def test_atomic_write_errors_name_the_target(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, error: int, where: str
) -> None:
    path = tmp_path / "out.bin"

    def fail(*args: object, **kwargs: object) -> None:
        raise OSError(
            error,
            os.strerror(error),
            *(() if where == "write" else (str(tmp_path / ".out.bin.x.tmp"),)),
        )

    target = {
        "write": (artifacts.os, "fsync"),
        "mkstemp": (artifacts.tempfile, "mkstemp"),
        "replace": (Path, "replace"),
    }[where]
    monkeypatch.setattr(*target, fail)
    with pytest.raises(OSError, match=os.strerror(error)) as caught:
        atomic_write_bytes(path, b"data")
    assert caught.value.errno == error
    assert caught.value.filename == str(path)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
