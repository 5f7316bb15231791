"""Artifacts of the pipeline's stages: content hashes, atomic writes, manifests, up-to-date checks.

Each stage writes its outputs into its own folder of the run directory (``DIR/dataset``,
``DIR/clusters``, …) and, last, a ``manifest.json`` beside them (DVC's ``deps``/``params``/``outs``):
the stage, its configuration and hash, its seed, the package versions, the hashes of the inputs
it was made from and the hash, size and row count of every output. A stage whose manifest
matches its configuration and inputs is up to date; a downstream stage checks its upstream
manifest with :func:`check_upstream` before reading anything.

Every file is written atomically (a temporary file in the same folder, then ``os.replace``), so
a reader never sees a half-written file, whatever interrupts the writer. Parquet tables are
written with fixed writer settings and no wall-clock anywhere, so equal tables give equal bytes.

Publication protocol (one writer, readers that never use a mix):

1. A writer holds the stage's lock (:func:`stage_lock`: an OS file lock beside the folder,
   ``DIR/.<stage>.lock``, released by the kernel when the process dies) for the whole stage,
   up-to-date check included; a second writer is refused, naming the holder's PID, or waits.
2. Before its first write it removes the manifest (:func:`begin_stage`): from then on the folder
   is not valid, and an interrupted rewrite never looks up to date.
3. It writes every output atomically, then the manifest last (:func:`write_manifest`), which
   lists the content hash of every output: the manifest is the publication.
4. A reader takes the manifest once (:func:`check_upstream`) and checks every byte it parses
   against it (:func:`read_output`): files of two writes never pass together, even while a
   writer is replacing them.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import importlib.metadata
import io
import json
import math
import os
import socket
import tempfile
import zipfile
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pkmpipe.config import Config
from pkmpipe.exceptions import ArtifactError, DataError, StageLockedError

if TYPE_CHECKING:
    import numpy as np
    import pyarrow as pa

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1

#: Writer settings of every Parquet file: fixed, so that equal tables give equal bytes.
#: No column statistics (nothing a reader needs, and nothing that may differ); one row group.
PARQUET_OPTIONS: dict[str, Any] = {
    "compression": "zstd",
    "compression_level": 3,
    "use_dictionary": True,
    "write_statistics": False,
    "version": "2.6",
    "data_page_version": "1.0",
    "data_page_size": 1 << 20,
    "row_group_size": 1 << 24,
    "write_page_index": False,
    "write_page_checksum": False,
    "store_schema": True,
}

#: Distributions whose versions every manifest records (those that shape the numbers).
VERSIONED = ("pkmpipe", "numpy", "scipy", "torch", "pyarrow", "joblib", "dask", "distributed")


class ArtifactWarning(UserWarning):
    """A stale or damaged intermediate file was found and is being replaced."""


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: Path | str) -> str:
    """Hex SHA-256 of the file's content (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def canonical_json(obj: Any) -> str:
    """Sorted-key, compact JSON: equal objects give equal text (and equal hashes)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


#: The key of a JSON description that holds the hash of the rest of it (:func:`description_hash`).
DESCRIPTION_HASH = "description_sha256"


def description_hash(doc: Mapping[str, Any]) -> str:
    """SHA-256 of a JSON description without its own :data:`DESCRIPTION_HASH` key (canonical
    JSON): written into the description last, it shows an edited one on reading."""
    return sha256_bytes(
        canonical_json({k: v for k, v in doc.items() if k != DESCRIPTION_HASH}).encode()
    )


def json_ready(obj: Any) -> Any:
    """``obj`` with numpy scalars/arrays as Python values, tuples as lists, NaN/inf as ``None``
    (strict JSON: every artifact's JSON is written with ``allow_nan=False`` semantics)."""
    import numpy as np

    if isinstance(obj, Mapping):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [json_ready(v) for v in obj.tolist()]
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def from_json(obj: Any) -> Any:
    """The inverse of :func:`json_ready` for the values of mappings: ``None`` back to NaN."""
    if isinstance(obj, Mapping):
        return {k: (math.nan if v is None else from_json(v)) for k, v in obj.items()}
    return obj


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: a temporary file beside it, fsync, ``os.replace``.

    An :class:`OSError` (disk full, permission denied, ``path`` a directory, …) names ``path``
    even where the system call did not (a failed ``write`` has no file name).
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        raise _named(e, path) from e
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        Path(tmp).replace(path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise _named(e, path) from e
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _named(e: OSError, path: Path) -> OSError:
    """``e`` with ``path`` as its file name where it has none or names our temporary file."""
    if e.filename is not None and not Path(str(e.filename)).name.startswith(f".{path.name}."):
        return e
    return type(e)(e.errno, e.strerror or str(e), str(path))


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode())


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """An ``.npz`` (readable by ``numpy.load(allow_pickle=False)``) with fixed zip timestamps,
    so equal arrays give equal bytes (``numpy.savez`` stamps the wall-clock)."""
    import numpy as np

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o644 << 16
            member = io.BytesIO()
            np.lib.format.write_array(
                member,
                np.asarray(arrays[name], order="C"),
                allow_pickle=False,  # 0-d stays 0-d
            )
            zf.writestr(info, member.getvalue())
    return buf.getvalue()


def table_bytes(table: pa.Table, metadata: Mapping[str, str] | None = None) -> bytes:
    """The Parquet encoding of ``table`` with :data:`PARQUET_OPTIONS`; ``metadata`` replaces the
    schema's key-value metadata (keep wall-clock out of it: it is part of the bytes)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = table.combine_chunks()
    table = table.replace_schema_metadata(dict(metadata) if metadata else None)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink, **PARQUET_OPTIONS)
    return bytes(sink.getvalue().to_pybytes())


def atomic_write_table(
    table: pa.Table, path: Path | str, metadata: Mapping[str, str] | None = None
) -> str:
    """Write ``table`` as Parquet to ``path`` atomically and deterministically.

    Returns the SHA-256 of the bytes written.
    """
    data = table_bytes(table, metadata)
    atomic_write_bytes(path, data)
    return sha256_bytes(data)


def package_versions() -> dict[str, str]:
    """Installed versions of the distributions in :data:`VERSIONED` (``"absent"`` if missing).

    Read from the installed metadata: nothing is imported.
    """
    versions: dict[str, str] = {}
    for name in VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions


def table_metadata(
    stage: str, config: Config, seed: int | None = None, inputs: Mapping[str, str] | None = None
) -> dict[str, str]:
    """Parquet key-value metadata of a stage's table: the stage, the configuration (JSON) and
    its hash, the seed, the versions and the input hashes. Deterministic (no wall-clock)."""
    return {
        "pkmpipe.stage": stage,
        "pkmpipe.config": canonical_json(config.to_dict()),
        "pkmpipe.config_hash": config.hash(),
        "pkmpipe.seed": "" if seed is None else str(seed),
        "pkmpipe.versions": canonical_json(package_versions()),
        "pkmpipe.inputs": canonical_json(dict(inputs or {})),
    }


def write_manifest(
    directory: Path | str,
    stage: str,
    config: Config,
    inputs: Mapping[str, str],
    outputs: Iterable[str],
    extra: Mapping[str, Any] | None = None,
    *,
    seed: int | None = None,
) -> dict[str, Any]:
    """Write ``directory/manifest.json`` (atomically) and return its content.

    Parameters
    ----------
    directory : path
        The stage's folder; ``outputs`` are file names inside it, hashed here.
    stage : str
        The command that made the folder (``"generate"``, ``"cluster"``, …).
    config : Config
        Its configuration (recorded in full, with its hash).
    inputs : mapping
        Name → hash of everything else the outputs were made from (upstream manifests, files).
    outputs : iterable of str
        The files the stage wrote; each gets its SHA-256, size and (Parquet) row count.
    extra : mapping, optional
        Stage-specific, JSON-ready summary (counts, timings); wall-clock belongs here.
    seed : int, optional
        The seed the stage drew its randomness from.
    """
    directory = Path(directory)
    files: dict[str, dict[str, Any]] = {}
    for name in outputs:
        path = directory / name
        entry: dict[str, Any] = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
        if path.suffix == ".parquet":
            import pyarrow.parquet as pq

            entry["rows"] = pq.ParquetFile(path).metadata.num_rows
        files[name] = entry
    manifest = {
        "format": MANIFEST_FORMAT,
        "stage": stage,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "config_hash": config.hash(),
        "seed": seed,
        "config": config.to_dict(),
        "versions": package_versions(),
        "inputs": dict(inputs),
        "outputs": files,
        **({"extra": dict(extra)} if extra else {}),
    }
    atomic_write_text(directory / MANIFEST, json.dumps(manifest, indent=2, sort_keys=False) + "\n")
    return manifest


def read_manifest(directory: Path | str) -> dict[str, Any]:
    """The manifest of a stage folder; :class:`ArtifactError` if missing or unreadable."""
    path = Path(directory) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise ArtifactError(f"{path} not found") from e
    except (OSError, ValueError) as e:
        raise ArtifactError(f"{path} is not a readable manifest ({e})") from e
    if not isinstance(manifest, dict) or "outputs" not in manifest:
        raise ArtifactError(f"{path} is not a pkmpipe manifest (no 'outputs')")
    return manifest


def damaged_outputs(directory: Path | str, manifest: Mapping[str, Any]) -> list[str]:
    """Outputs listed in ``manifest`` that are missing or whose content hash differs."""
    directory = Path(directory)
    bad: list[str] = []
    for name, entry in manifest.get("outputs", {}).items():
        path = directory / name
        if not path.is_file() or sha256_file(path) != entry.get("sha256"):
            bad.append(name)
    return bad


def config_differences(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    """``section.key: old -> new`` for every key that differs between two configuration dicts;
    only ``machine.kind: old -> new`` when the machines are of different kinds (their machine,
    workspace and limits sections differ as a whole, and listing every key buries the cause)."""
    kinds = (old.get("machine", {}).get("kind"), new.get("machine", {}).get("kind"))
    if None not in kinds and kinds[0] != kinds[1]:
        return [f"machine.kind: {kinds[0]} -> {kinds[1]} (another machine)"]
    diffs: list[str] = []
    for section in sorted(set(old) | set(new)):
        a, b = old.get(section, {}), new.get(section, {})
        for key in sorted(set(a) | set(b)):
            if a.get(key, "<absent>") != b.get(key, "<absent>"):
                before, after = a.get(key, "<absent>"), b.get(key, "<absent>")
                diffs.append(f"{section}.{key}: {before} -> {after}")
    return diffs


def manifest_differences(
    manifest: Mapping[str, Any], config: Config, inputs: Mapping[str, str]
) -> list[str]:
    """What differs between a manifest and a configuration + inputs (empty if they match)."""
    diffs: list[str] = []
    if manifest.get("config_hash") != config.hash():
        diffs += config_differences(manifest.get("config", {}), config.to_dict()) or [
            f"config hash: {manifest.get('config_hash')} -> {config.hash()}"
        ]
    old_inputs = manifest.get("inputs", {})
    for name in sorted(set(old_inputs) | set(inputs)):
        if old_inputs.get(name) != inputs.get(name):
            diffs.append(f"input {name}: {old_inputs.get(name)} -> {inputs.get(name)}")
    return diffs


def is_up_to_date(directory: Path | str, config_hash: str, input_hashes: Mapping[str, str]) -> bool:
    """True if ``directory`` holds a manifest made with this configuration hash and these inputs,
    and every output it lists is present with its recorded content hash."""
    try:
        manifest = read_manifest(directory)
    except ArtifactError:
        return False
    return (
        manifest.get("config_hash") == config_hash
        and manifest.get("inputs") == dict(input_hashes)
        and not damaged_outputs(directory, manifest)
    )


def check_upstream(run_dir: Path | str, stage_name: str, command_hint: str) -> dict[str, Any]:
    """The manifest of the upstream folder ``run_dir/stage_name``, checked before use.

    Raises :class:`ArtifactError` with the command to run if the folder or its manifest is
    missing, or if an output was changed or removed since the manifest was written.
    """
    directory = Path(run_dir) / stage_name
    expect_upstream(run_dir, stage_name, command_hint)
    manifest = read_manifest(directory)
    bad = damaged_outputs(directory, manifest)
    if bad:
        writer = lock_holder(directory)
        if writer is not None:
            raise ArtifactError(
                f"{directory} is being rewritten by {writer}: wait for it to "
                "finish, then run the command again"
            )
        raise ArtifactError(
            f"{directory}: {', '.join(bad)} missing or changed since `{command_hint}` wrote "
            f"{MANIFEST} (content hash mismatch): run `{command_hint} --force`"
        )
    return manifest


def upstream_ready(
    run_dir: Path | str, stages: Iterable[tuple[str, str]], wait: bool = False
) -> None:
    """Check, before a stage takes its own lock, that every ``(stage_name, command_hint)``
    upstream of it has a manifest (:func:`expect_upstream`: nothing hashed, nothing created);
    with ``wait``, first wait for any process still writing one of them."""
    for stage_name, command_hint in stages:
        if wait:
            wait_for_writer(Path(run_dir) / stage_name)
        expect_upstream(run_dir, stage_name, command_hint)


def expect_upstream(run_dir: Path | str, stage_name: str, command_hint: str) -> None:
    """Raise the :class:`ArtifactError` of :func:`check_upstream` if ``run_dir/stage_name``
    has no manifest (missing, interrupted, or being written), without hashing anything: the
    cheap check a stage makes before it takes its own lock (and creates its lock file)."""
    directory = Path(run_dir) / stage_name
    if not (directory / MANIFEST).is_file():
        if Path(run_dir).exists() and not Path(run_dir).is_dir():
            raise ArtifactError(f"{run_dir} is a file, not a run directory (--run-dir)")
        writer = lock_holder(directory)
        if writer is not None:
            raise ArtifactError(
                f"{directory} is being written by {writer}: wait for it to "
                "finish, then run the command again"
            )
        if directory.is_dir():
            raise ArtifactError(
                f"{directory} has no {MANIFEST} (an interrupted run?): run `{command_hint}`"
            )
        raise ArtifactError(f"{directory} not found: run `{command_hint}` first")


# --- one writer per stage, verified readers ------------------------------------------------------


def lock_path(directory: Path | str) -> Path:
    """The lock file of a stage folder: ``.<name>.lock`` beside it (it outlives the folder)."""
    directory = Path(directory)
    return directory.parent / f".{directory.name}.lock"


@contextlib.contextmanager
def stage_lock(directory: Path | str, command: str, *, wait: bool = False) -> Iterator[None]:
    """Hold the writer's lock of the stage folder ``directory`` while the block runs.

    An exclusive ``flock`` on :func:`lock_path` (created with its parent, the run directory);
    the kernel releases it when the process ends, however it ends, so a killed writer never
    leaves a stale lock. The holder records its PID, command and start time in the file.

    Parameters
    ----------
    directory : path
        The stage folder (``DIR/dataset``, ``DIR/model``, …).
    command : str
        What is writing (``"pkm generate"``), shown to a second writer.
    wait : bool
        Block until the holder finishes, instead of refusing.

    Raises
    ------
    StageLockedError
        Another process holds the lock and ``wait`` is false; the message names its PID.
    """
    import fcntl  # POSIX only: imported here, so that the module imports anywhere

    path = lock_path(directory)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as e:
        # name the folder the user gave (the run directory), not the lock file inside it
        raise OSError(e.errno, e.strerror, str(path.parent)) from e
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise StageLockedError(
                    f"{directory} is being written by {_holder(fd)}: wait for it to finish, "
                    "or pass --wait to start when it has"
                ) from None
            fcntl.flock(fd, fcntl.LOCK_EX)
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command,
            "since": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
        try:
            yield
        finally:
            os.ftruncate(fd, 0)  # no holder recorded once released
    finally:
        os.close(fd)  # releases the lock


def lock_holder(directory: Path | str) -> str | None:
    """Who holds the writer's lock of ``directory`` (``"pkm generate (PID 123, …)"``), or
    ``None`` if nobody does. Never blocks."""
    import fcntl  # POSIX only: imported here, so that the module imports anywhere

    path = lock_path(directory)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _holder(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def wait_for_writer(directory: Path | str) -> None:
    """Block while another process holds the writer's lock of ``directory`` (return at once if
    none does): a stage started with ``--wait`` waits for the writer of its inputs too."""
    import fcntl  # POSIX only: imported here, so that the module imports anywhere

    try:
        fd = os.open(lock_path(directory), os.O_RDONLY)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH)  # granted once no writer holds it
    finally:
        os.close(fd)


def _holder(fd: int) -> str:
    """The holder recorded in an open lock file (it writes itself in just after locking)."""
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
    except (OSError, ValueError):
        info = {}
    if not isinstance(info, dict) or "pid" not in info:
        return "another process (PID not recorded yet)"
    host = info.get("host")
    where = "" if host in (None, socket.gethostname()) else f" on {host}"
    return (
        f"`{info.get('command', '?')}` (PID {info['pid']}{where}, since {info.get('since', '?')})"
    )


def begin_stage(directory: Path | str) -> None:
    """Start rewriting a stage folder: create it and remove its manifest first, so that from
    now until :func:`write_manifest` publishes the new outputs the folder is not valid (an
    interrupted rewrite never looks up to date). Call it under :func:`stage_lock`."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    (directory / MANIFEST).unlink(missing_ok=True)


def read_output(
    directory: Path | str, manifest: Mapping[str, Any], name: str, command_hint: str
) -> bytes:
    """The bytes of output ``name`` of a stage folder, checked against ``manifest``'s hash.

    Readers parse these bytes, never the file again: what they use is exactly what the manifest
    lists, even if a writer replaces the file meanwhile.

    Raises
    ------
    ArtifactError
        ``name`` is not listed, is missing, or its content differs from the manifest (a
        concurrent writer is named if there is one).
    """
    directory = Path(directory)
    entry = manifest.get("outputs", {}).get(name)
    if not isinstance(entry, Mapping) or "sha256" not in entry:
        raise ArtifactError(
            f"{directory / MANIFEST} does not list {name}: run `{command_hint} --force`"
        )
    path = directory / name
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        data = None
    if data is None or sha256_bytes(data) != entry["sha256"]:
        what = "is missing" if data is None else "does not match its hash in " + MANIFEST
        writer = lock_holder(directory)
        if writer is not None:
            raise ArtifactError(
                f"{path} {what}: {directory} is being rewritten by {writer}; wait for it to "
                "finish and run the command again"
            )
        raise ArtifactError(
            f"{path} {what} (changed since `{command_hint}` wrote it): run `{command_hint} --force`"
        )
    return data


def read_output_json(
    directory: Path | str, manifest: Mapping[str, Any], name: str, command_hint: str
) -> Any:
    """:func:`read_output` parsed as JSON (:class:`ArtifactError` if it is not JSON)."""
    data = read_output(directory, manifest, name, command_hint)
    try:
        return json.loads(data)
    except ValueError as e:
        raise ArtifactError(
            f"{Path(directory) / name} is not valid JSON ({e}): run `{command_hint} --force`"
        ) from e


def read_output_table(
    directory: Path | str,
    manifest: Mapping[str, Any],
    name: str,
    command_hint: str,
    columns: Iterable[str] | None = None,
) -> pa.Table:
    """:func:`read_output` parsed as a Parquet table (only ``columns``, if given; a missing one
    is a :class:`DataError`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    data = read_output(directory, manifest, name, command_hint)
    path = Path(directory) / name
    try:
        file = pq.ParquetFile(pa.BufferReader(data))
        if columns is not None:
            missing = [c for c in columns if c not in file.schema_arrow.names]
            if missing:
                raise DataError(f"{path} lacks the columns {', '.join(missing)}")
        return file.read(columns=None if columns is None else list(columns))
    except (pa.ArrowException, OSError, ValueError) as e:
        if isinstance(e, DataError):
            raise
        raise ArtifactError(
            f"{path} is not a readable Parquet file ({e}): run `{command_hint} --force`"
        ) from e
