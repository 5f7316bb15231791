"""The ``generate`` stage: plan many trajectories with ALD, in parallel and resumable (SPEC §6, §9).

Layout of ``DIR/dataset``::

    samples.parquet       one row per trajectory and sample k = 0 … N-1
    trajectories.parquet  one row per trajectory: pair, split, status, cost terms, iterations
    timings.parquet       wall-clock seconds per trajectory (not data: varies between runs)
    manifest.json         configuration, hashes of pairs and outputs, versions, summary
    parts/part-XXXXX.parquet, parts/part-XXXXX.json
                          one finished chunk of trajectories: its samples, and a sidecar with
                          its trajectory rows, timings and the hashes that make it valid

The trajectories are cut into chunks of at most ``solver.batch_size`` (the cut depends on the
configuration only); each chunk is one :func:`pkmpipe.ald.solve_batch` call, on a joblib
(loky) or dask worker. A finished chunk is written at once as a part; a rerun reuses every valid
part and plans the rest, so an interrupted run resumes where it stopped. The final tables are
assembled from the parts with deterministic writer settings: their bytes do not depend on the
number of workers, the backend or interruptions.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import json
import math
import os
import threading
import time
import uuid
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pkmpipe.artifacts import (
    MANIFEST,
    ArtifactWarning,
    atomic_write_bytes,
    atomic_write_table,
    atomic_write_text,
    begin_stage,
    canonical_json,
    config_differences,
    is_up_to_date,
    manifest_differences,
    read_manifest,
    sha256_bytes,
    sha256_file,
    stage_lock,
    table_bytes,
    table_metadata,
    write_manifest,
)
from pkmpipe.config import Config
from pkmpipe.dataset.pairs import (
    admissible_ends,
    check_pairs,
    dataset_splits,
    draw_pairs,
    pairs_hash,
)
from pkmpipe.dataset.schema import (
    STATUSES,
    samples_schema,
    samples_table,
    timings_table,
    trajectories_schema,
    trajectories_table,
    trajectory_row,
)
from pkmpipe.exceptions import ArtifactError, ConfigError
from pkmpipe.run_layout import DATASET, GENERATE_CMD, SAMPLES, TIMINGS, TRAJECTORIES
from pkmpipe.threads import single_thread

STAGE = "generate"
COMMAND = GENERATE_CMD
DATASET_DIR = DATASET
PARTS_DIR = "parts"
SAMPLES_FILE, TRAJECTORIES_FILE, TIMINGS_FILE = SAMPLES, TRAJECTORIES, TIMINGS
OUTPUTS = (SAMPLES_FILE, TRAJECTORIES_FILE, TIMINGS_FILE)
PART_FORMAT = 1
BACKENDS = ("loky", "dask")
#: Import path of the batch solver (``module:function``, the signature of ``solve_batch``).
DEFAULT_SOLVER = "pkmpipe.ald:solve_batch"
DASK_HINT = 'the dask backend needs dask.distributed: pip install "pkmpipe[dask]"'

ProgressCallback = Callable[[int, int], None]


# --- chunks and parts --------------------------------------------------------------------------


@dataclass(frozen=True)
class Chunk:
    """A contiguous run of trajectories planned together (one ``solve_batch`` call)."""

    index: int
    first: int
    pairs: np.ndarray  # (m, 2 d): start then goal pose (x0, y0, xT, yT)
    splits: tuple[str, ...]

    @property
    def traj_ids(self) -> range:
        return range(self.first, self.first + len(self.splits))

    @property
    def name(self) -> str:
        return f"part-{self.index:05d}"


@dataclass(frozen=True)
class ChunkResult:
    """What a worker returns: the chunk's samples as Parquet bytes, and one record per trajectory
    (its ``trajectories`` row, ``solve_seconds``, ``active`` counts, ``error`` message)."""

    index: int
    samples: bytes
    records: list[dict[str, Any]]
    warnings: int


def chunk_size(n: int, batch_size: int) -> int:
    """Size of the chunks: as even as possible, at most ``batch_size`` (configuration only)."""
    if n <= 0:
        return 1
    return math.ceil(n / math.ceil(n / batch_size))


def make_chunks(pairs: np.ndarray, splits: Sequence[str], size: int) -> list[Chunk]:
    """Cut the trajectories into consecutive chunks of ``size`` (the last one may be shorter)."""
    return [
        Chunk(i, first, pairs[first : first + size], tuple(splits[first : first + size]))
        for i, first in enumerate(range(0, len(pairs), size))
    ]


def plan_chunk(config: Config, chunk: Chunk, solver: str = DEFAULT_SOLVER) -> ChunkResult:
    """Plan the trajectories of one chunk (runs on a worker; pure apart from wall-clock).

    One ``solve_batch`` call for the whole chunk; should it raise, each trajectory is solved
    alone (a batch of one) and a trajectory whose solve still raises gets status ``error`` and
    NaN samples. The chunks are cut from the configuration alone, never from the number of
    workers: ``solve_batch`` agrees with itself across batch compositions only to round-off.
    Warnings (``ConvergenceWarning`` of every nonconverged solve) are counted, not shown: a
    failure is data, recorded in its status.
    """
    from pkmpipe.ocp.problem import PlanningProblem, make_problem

    solve_batch = _import_solver(solver)
    m = len(chunk.splits)
    results: list[Any] = [None] * m
    errors: list[str | None] = [None] * m
    seconds = np.zeros(m)
    d = config.machine.n_dof
    with _SOLVE_LOCK, single_thread(), warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        problems: dict[int, PlanningProblem] = {}
        for i, p in enumerate(chunk.pairs):
            try:
                problems[i] = make_problem(config, p[:d], p[d:])
            except Exception as e:
                errors[i] = _describe(e)
        idx = list(problems)
        t0 = time.perf_counter()
        try:
            batch = list(solve_batch([problems[i] for i in idx]))
            if len(batch) != len(idx):
                raise RuntimeError(f"solve_batch returned {len(batch)} results for {len(idx)}")
            wall = time.perf_counter() - t0
            cpu = np.array([max(float(getattr(r, "cpu_seconds", 0.0)), 0.0) for r in batch])
            share = cpu / cpu.sum() if cpu.sum() > 0 else np.full(len(idx), 1.0 / max(len(idx), 1))
            for j, i in enumerate(idx):
                results[i] = batch[j]
                seconds[i] = wall * share[j]
        except Exception:
            for i in idx:
                t1 = time.perf_counter()
                try:
                    results[i] = solve_batch([problems[i]])[0]
                except Exception as e:
                    errors[i] = _describe(e)
                seconds[i] = time.perf_counter() - t1
    tables = []
    records: list[dict[str, Any]] = []
    N = config.problem.N
    for i, traj_id in enumerate(chunk.traj_ids):
        start, goal = chunk.pairs[i, :d], chunk.pairs[i, d:]
        split = chunk.splits[i]
        result = results[i]
        try:
            table = samples_table(result, traj_id, split, config.machine, N)
            row = trajectory_row(result, traj_id, split, start, goal, config.machine)
        except Exception as e:  # a malformed result is an error row, not a crash
            result, errors[i] = None, _describe(e)
            table = samples_table(None, traj_id, split, config.machine, N)
            row = trajectory_row(None, traj_id, split, start, goal, config.machine)
        tables.append(table)
        active = {} if result is None else {str(k): int(v) for k, v in result.active.items()}
        records.append(
            {"row": row, "solve_seconds": float(seconds[i]), "active": active, "error": errors[i]}
        )
    import pyarrow as pa

    samples = table_bytes(pa.concat_tables(tables))
    return ChunkResult(chunk.index, samples, records, len(caught))


def _import_solver(path: str) -> Callable[..., Any]:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def _describe(e: BaseException) -> str:
    return f"{type(e).__name__}: {e}".splitlines()[0][:500]


#: Chunks solved on threads of one process (a threaded dask worker) take turns: the warning
#: filters and torch's thread count they set are process-wide. Processes run in parallel.
_SOLVE_LOCK = threading.Lock()


def _part_record(
    chunk: Chunk,
    fingerprint: Mapping[str, str],
    samples_sha: str,
    records: list[dict[str, Any]],
    warnings_count: int,
) -> dict[str, Any]:
    return {
        "format": PART_FORMAT,
        "chunk": chunk.index,
        "first": chunk.first,
        "count": len(chunk.splits),
        **fingerprint,
        "samples_sha256": samples_sha,
        "records": records,
        "records_sha256": sha256_bytes(canonical_json(records).encode()),
        "warnings": warnings_count,
    }


def write_part(
    parts_dir: Path, chunk: Chunk, fingerprint: Mapping[str, str], result: ChunkResult
) -> dict[str, Any]:
    """Write a finished chunk: its samples, then its sidecar (last, so that it marks the part
    complete); both atomically. Returns the sidecar."""
    atomic_write_bytes(parts_dir / f"{chunk.name}.parquet", result.samples)
    record = _part_record(
        chunk, fingerprint, sha256_bytes(result.samples), result.records, result.warnings
    )
    atomic_write_text(parts_dir / f"{chunk.name}.json", json.dumps(record) + "\n")
    return record


def read_part(
    parts_dir: Path, chunk: Chunk, fingerprint: Mapping[str, str]
) -> tuple[dict[str, Any] | None, str | None]:
    """The sidecar of a valid part, or ``(None, reason)``; reason ``None`` means simply absent
    (never finished), otherwise why the part is damaged or foreign."""
    side = parts_dir / f"{chunk.name}.json"
    data = parts_dir / f"{chunk.name}.parquet"
    if not side.is_file():
        return None, None
    try:
        record = json.loads(side.read_text())
    except (OSError, ValueError):
        return None, "its sidecar is not readable JSON"
    if not isinstance(record, dict):
        return None, "its sidecar is not a part record"
    for key, expected in (
        *fingerprint.items(),
        ("format", PART_FORMAT),
        ("chunk", chunk.index),
        ("first", chunk.first),
        ("count", len(chunk.splits)),
    ):
        if record.get(key) != expected:
            return None, f"it was made with {key} = {record.get(key)!r}, expected {expected!r}"
    records = record.get("records")
    if (
        not isinstance(records, list)
        or len(records) != len(chunk.splits)
        or (sha256_bytes(canonical_json(records).encode()) != record.get("records_sha256"))
    ):
        return None, "its trajectory records do not match their hash"
    if not data.is_file():
        return None, f"{data.name} is missing"
    if sha256_file(data) != record.get("samples_sha256"):
        return None, f"{data.name} does not match its hash (corrupted)"
    return record, None


# --- the stage ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class GenerateReport:
    """What :func:`generate_dataset` did.

    ``summary`` is the manifest's ``extra``: status counts, solve-time, cost, travel-time and
    active-constraint figures, pairs, run facts (JSON-ready).
    """

    directory: Path
    up_to_date: bool
    summary: dict[str, Any]
    planned: int = 0
    reused: int = 0
    replaced: tuple[str, ...] = field(default=())


def dataset_dir(run_dir: Path | str) -> Path:
    return Path(run_dir) / DATASET_DIR


def generate_dataset(
    config: Config,
    run_dir: Path | str = "data",
    *,
    pairs: np.ndarray | None = None,
    pairs_source: str | None = None,
    jobs: int | None = None,
    backend: str = "loky",
    scheduler: str | None = None,
    force: bool = False,
    progress: ProgressCallback | None = None,
    solver: str = DEFAULT_SOLVER,
    wait: bool = False,
) -> GenerateReport:
    """Plan the data set into ``run_dir/dataset`` (resuming, or skipping it if up to date).

    One writer at a time: the stage's lock (:func:`~pkmpipe.artifacts.stage_lock`) is held
    throughout, and the manifest, written last, publishes the tables.

    Parameters
    ----------
    config : Config
        Everything that shapes the data: ``dataset`` (count, seed, min distance, split
        fractions), the problem, the solver. Its hash and content go into every artifact; the
        sections of later stages (:data:`LATER_SECTIONS`) are ignored (recorded as defaults).
    run_dir : path
        The pipeline's run directory.
    pairs : (n, 2 d) array, optional
        Start/goal pairs (m) to plan instead of random ones
        (:func:`~pkmpipe.dataset.pairs.read_pairs`);
        ``dataset.n_trajectories`` becomes ``n``.
    pairs_source : str, optional
        Where the pairs come from (a file name), for the manifest.
    jobs : int, optional
        Number of parallel workers (default: all cores). Changes the speed only, never the data.
    backend : {"loky", "dask"}
        joblib's loky processes, or dask.distributed (``scheduler`` address, or a LocalCluster
        of ``jobs`` single-threaded worker processes started and closed here).
    force : bool
        Replace an existing data set made from another configuration or other pairs.
    progress : callable, optional
        ``progress(done, total)`` in trajectories, after each finished chunk (and at the start).
    solver : str
        ``module:function`` of the batch solver (default :data:`DEFAULT_SOLVER`).
    wait : bool
        If another process is writing ``run_dir/dataset``, wait for it instead of refusing.

    Raises
    ------
    ArtifactError
        ``run_dir/dataset`` holds a data set of another configuration or pairs (naming what
        differs) and ``force`` is false.
    StageLockedError
        Another process is writing ``run_dir/dataset`` (its PID is named) and ``wait`` is false.
    ConfigError
        Unknown backend, ``jobs < 1``, or ``scheduler`` without the dask backend; a solve that
        would need more memory than is available.
    DataError
        ``pairs`` hold a duplicate or a pair closer than ``dataset.min_distance``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"--backend {backend!r} is not allowed; allowed: {', '.join(BACKENDS)}")
    if scheduler is not None and backend != "dask":
        raise ConfigError(f"--scheduler {scheduler} needs --backend dask")
    jobs = default_jobs() if jobs is None else jobs
    if jobs < 1:
        raise ConfigError(f"--jobs {jobs} is not allowed: it must be at least 1")
    started = time.perf_counter()
    config = data_config(config)
    ds = config.dataset
    if pairs is None:
        pairs = draw_pairs(
            ds.n_trajectories, ds.seed, config.workspace, ds.min_distance, admissible_ends(config)
        )
        source = "random"
    else:
        source = pairs_source or "array"
        pairs = check_pairs(
            pairs,
            config.workspace,
            ds.min_distance,
            "pairs" if pairs_source is None else f"pairs of {pairs_source}",
            admissible_ends(config),
            ", ".join(sorted(set(config.machine.task_units))),
        )
        config = config.replace(dataset=dataclasses.replace(ds, n_trajectories=len(pairs)))
    with stage_lock(dataset_dir(run_dir), COMMAND, wait=wait):
        return _generate(
            config,
            run_dir,
            pairs,
            source,
            jobs,
            backend,
            scheduler,
            force,
            progress,
            solver,
            started,
        )


def _generate(
    config: Config,
    run_dir: Path | str,
    pairs: np.ndarray,
    source: str,
    jobs: int,
    backend: str,
    scheduler: str | None,
    force: bool,
    progress: ProgressCallback | None,
    solver: str,
    started: float,
) -> GenerateReport:
    """:func:`generate_dataset` under the stage's lock, on validated arguments."""
    ds = config.dataset
    phash = pairs_hash(pairs)
    inputs = {"pairs": phash}
    out = dataset_dir(run_dir)

    if (out / MANIFEST).is_file():
        manifest = read_manifest(out)
        diffs = manifest_differences(manifest, config, inputs)
        if not force:
            if diffs:
                raise ArtifactError(
                    f"{out} holds a data set made from a different configuration or pairs ("
                    f"{'; '.join(diffs)}); use --force to replace it, or another --run-dir"
                )
            if is_up_to_date(out, config.hash(), inputs):
                summary = dict(manifest.get("extra", {}))
                return GenerateReport(out, True, summary)
    parts_dir = out / PARTS_DIR
    if force:
        _remove_stage_files(out)
    begin_stage(out)  # the stage is being rewritten: not valid meanwhile
    parts_dir.mkdir(parents=True, exist_ok=True)

    splits = dataset_splits(len(pairs), ds)
    size = chunk_size(len(pairs), config.solver.batch_size)
    chunks = make_chunks(pairs, [str(s) for s in splits], size)
    fingerprint = {"config_hash": config.hash(), "pairs_hash": phash}

    done: dict[int, dict[str, Any]] = {}
    replaced: list[str] = []
    for chunk in chunks:
        record, reason = read_part(parts_dir, chunk, fingerprint)
        if record is not None:
            done[chunk.index] = record
        elif reason is not None:
            replaced.append(chunk.name)
            warnings.warn(
                f"{parts_dir / chunk.name}: {reason}; planning it again",
                ArtifactWarning,
                stacklevel=2,
            )
    _remove_foreign_parts(parts_dir, {c.name for c in chunks})
    reused = sum(len(chunks[i].splits) for i in done)
    total = len(pairs)
    if progress is not None:
        progress(reused, total)

    todo = [c for c in chunks if c.index not in done]
    planned = 0
    workers = _workers(backend, jobs, scheduler, len(todo))
    if todo and scheduler is None:
        from pkmpipe.resources import check_solve_memory

        check_solve_memory(config.problem.N, max(len(c.splits) for c in todo), workers)
    with _executor(backend, workers, scheduler, len(todo)) as (run, workers):
        for result in run(config, todo, solver):
            chunk = chunks[result.index]
            done[result.index] = write_part(parts_dir, chunk, fingerprint, result)
            planned += len(chunk.splits)
            if progress is not None:
                progress(reused + planned, total)

    records = [rec for c in chunks for rec in done[c.index]["records"]]
    summary = _summary(records, config, source, phash, len(chunks), size)
    summary["solver_warnings"] = sum(int(done[c.index].get("warnings", 0)) for c in chunks)
    summary["run"] = {
        "jobs": jobs,
        "workers": workers,
        "backend": backend,
        "scheduler": scheduler,
        "planned": planned,
        "reused": reused,
        "replanned_parts": replaced,
        "wall_seconds": round(time.perf_counter() - started, 3),
    }
    _assemble(out, chunks, done, records, config, inputs)
    write_manifest(out, STAGE, config, inputs, OUTPUTS, summary, seed=ds.seed)
    return GenerateReport(out, False, summary, planned, reused, tuple(replaced))


#: Sections of the configuration that belong to later stages: they do not shape the data set.
LATER_SECTIONS = ("cluster", "train", "online", "evaluate")
#: Sections that define the planning problem: a stage that reads the data set refuses one
#: generated with other values of these (the ``dataset`` and ``solver`` sections may differ).
PROBLEM_SECTIONS = ("machine", "workspace", "limits", "cost", "problem")


def check_same_problem(
    directory: Path, manifest: Mapping[str, Any], config: Config, command: str
) -> None:
    """Refuse a data set (``directory``, its ``manifest``) generated for another problem than
    ``config``'s (:data:`PROBLEM_SECTIONS`), naming the keys that differ; ``command`` is the
    reader (``"pkm cluster"``), told to get the same settings."""
    current = config.to_dict()
    recorded = manifest.get("config", {})
    diffs = config_differences(
        {s: recorded.get(s, {}) for s in PROBLEM_SECTIONS},
        {s: current[s] for s in PROBLEM_SECTIONS},
    )
    if diffs:
        raise ArtifactError(
            f"{directory} was generated for another problem ({'; '.join(diffs)}): pass the same "
            f"settings to `{command}`, or run `{COMMAND} --force`"
        )


def data_config(config: Config) -> Config:
    """``config`` with the later stages' sections at their defaults: what the data stage
    hashes and records, so that tuning clustering, training or evaluation never invalidates
    a data set."""
    defaults = Config()
    return config.replace(**{s: getattr(defaults, s) for s in LATER_SECTIONS})


def _workers(backend: str, jobs: int, scheduler: str | None, n_tasks: int) -> int:
    """Workers started for ``n_tasks`` chunks: at most one per chunk and, on this machine, one
    per core (single-threaded solves gain nothing from more); a scheduler's cluster has its own
    (counted when connected)."""
    if scheduler is not None:
        return jobs
    if n_tasks == 0:
        return 0
    return max(1, min(jobs, n_tasks, default_jobs()))


def default_jobs() -> int:
    """All the cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


def _remove_stage_files(out: Path) -> None:
    """Remove what this stage wrote (and only that) before a forced rewrite."""
    (out / MANIFEST).unlink(missing_ok=True)
    for name in OUTPUTS:
        (out / name).unlink(missing_ok=True)
    parts_dir = out / PARTS_DIR
    if parts_dir.is_dir():
        for path in parts_dir.glob("part-*.*"):
            path.unlink()


def _remove_foreign_parts(parts_dir: Path, expected: set[str]) -> None:
    """Drop parts of another chunk layout, and temporary files a killed writer left behind."""
    for path in parts_dir.iterdir():
        stem = path.name.split(".")[0]
        if path.name.startswith(".part-") and path.name.endswith(".tmp"):
            path.unlink()
        elif path.name.startswith("part-") and stem not in expected:
            warnings.warn(
                f"{path}: not a part of this data set's layout; removing it",
                ArtifactWarning,
                stacklevel=3,
            )
            path.unlink()


def _assemble(
    out: Path,
    chunks: Sequence[Chunk],
    done: Mapping[int, Mapping[str, Any]],
    records: Sequence[Mapping[str, Any]],
    config: Config,
    inputs: Mapping[str, str],
) -> None:
    """Final tables from the parts, each written atomically with deterministic settings."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    # ParquetFile, not read_table: the latter imports pyarrow.dataset (a quarter second)
    parts = [pq.ParquetFile(out / PARTS_DIR / f"{c.name}.parquet").read() for c in chunks]
    machine = config.machine
    samples = pa.concat_tables(parts).cast(samples_schema(machine))
    samples = samples.sort_by([("traj_id", "ascending"), ("k", "ascending")])
    trajectories = trajectories_table([r["row"] for r in records], machine)
    trajectories = trajectories.cast(trajectories_schema(machine)).sort_by("traj_id")
    meta = table_metadata(STAGE, config, config.dataset.seed, inputs)
    atomic_write_table(samples, out / SAMPLES_FILE, meta)
    atomic_write_table(trajectories, out / TRAJECTORIES_FILE, meta)
    timings = timings_table(
        [r["row"]["traj_id"] for r in records], [r["solve_seconds"] for r in records]
    )
    atomic_write_table(timings, out / TIMINGS_FILE, meta)


def _summary(
    records: Sequence[Mapping[str, Any]],
    config: Config,
    source: str,
    phash: str,
    n_parts: int,
    size: int,
) -> dict[str, Any]:
    rows = [r["row"] for r in records]
    counts = {s: 0 for s in STATUSES}
    for row in rows:
        counts[row["status"]] = counts.get(row["status"], 0) + 1
    seconds = np.array([r["solve_seconds"] for r in records])
    ok = [row for row in rows if row["status"] != "error"]

    def span(key: str) -> list[float] | None:
        values = [row[key] for row in ok if math.isfinite(row[key])]
        return [min(values), max(values)] if values else None

    active: dict[str, int] = {}
    for r in records:
        for kind, n in r["active"].items():
            active[kind] = active.get(kind, 0) + int(n)
    return {
        "n_trajectories": len(rows),
        "n_samples": len(rows) * config.problem.N,
        "status_counts": counts,
        "solve_seconds": {
            "total": float(seconds.sum()),
            "median": float(np.median(seconds)) if seconds.size else 0.0,
            "max": float(seconds.max()) if seconds.size else 0.0,
        },
        "cost_range": span("cost"),
        "travel_time_range": span("tf"),
        "active_constraints": dict(sorted(active.items())),
        "errors": {
            str(row["traj_id"]): r["error"]
            for row, r in zip(rows, records, strict=True)
            if r["error"]
        },
        "pairs": {"source": source, "hash": phash},
        "chunks": {"count": n_parts, "size": size},
    }


# --- backends ----------------------------------------------------------------------------------

Runner = Callable[[Config, Sequence[Chunk], str], Iterator[ChunkResult]]


@contextlib.contextmanager
def _executor(
    backend: str, workers: int, scheduler: str | None, n_tasks: int
) -> Iterator[tuple[Runner, int]]:
    """A function running chunks and yielding their results as they finish, and the number of
    workers it runs them on (a scheduler's, once connected)."""
    if n_tasks == 0:
        yield (lambda config, chunks, solver: iter(())), 0
    elif backend == "dask":
        with _dask_client(workers, scheduler) as client:
            if scheduler is not None:
                workers = len(client.scheduler_info().get("workers", {}))
            yield (
                (lambda config, chunks, solver: _run_dask(client, config, chunks, solver)),
                (workers),
            )
    elif workers == 1:
        yield (lambda config, chunks, solver: (plan_chunk(config, c, solver) for c in chunks)), 1
    else:
        yield (lambda config, chunks, solver: _run_loky(workers, config, chunks, solver)), workers


def _run_loky(
    jobs: int, config: Config, chunks: Sequence[Chunk], solver: str
) -> Iterator[ChunkResult]:
    from joblib import Parallel, delayed
    from joblib.externals.loky import get_reusable_executor

    # each worker watches this process from its start: it exits if we die, even by SIGKILL
    parallel = Parallel(
        n_jobs=jobs,
        backend="loky",
        return_as="generator_unordered",
        initializer=exit_with_parent,
        initargs=(os.getpid(),),
    )
    try:
        yield from parallel(delayed(plan_chunk)(config, c, solver) for c in chunks)
    finally:
        # idle workers would otherwise linger until the interpreter exits, and it waits for them
        get_reusable_executor().shutdown(wait=False, kill_workers=True)


#: Seconds between two checks of a worker's parent.
PARENT_POLL_SECONDS = 0.2
_WATCHED: set[int] = set()


def exit_with_parent(parent: int) -> None:
    """Make this worker process exit as soon as its parent process ``parent`` is gone.

    Workers are started by the command's process; if it dies, however (SIGKILL included: no
    handler runs, nothing is sent to the workers), the kernel re-parents them and a daemon
    thread that polls ``os.getppid()`` every :data:`PARENT_POLL_SECONDS` ends the process
    (``os._exit``: nothing of an orphan's work is worth finishing). For workers started
    directly by ``parent`` (loky's): one whose parent is already another process is an orphan
    and exits at the first poll. Does nothing in ``parent`` itself, or if already watching.
    """
    if os.getpid() == parent or parent in _WATCHED:
        return
    _WATCHED.add(parent)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_SECONDS)
        os._exit(1)

    threading.Thread(target=watch, name="pkmpipe-exit-with-parent", daemon=True).start()


@contextlib.contextmanager
def _dask_client(jobs: int, scheduler: str | None) -> Iterator[Any]:
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as e:
        raise ConfigError(DASK_HINT) from e
    import logging

    if scheduler is not None:
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as e:
            raise ConfigError(f"--scheduler {scheduler}: cannot connect ({e})") from e
        with client:
            yield client
        return
    # single-threaded BLAS in the worker processes, set before they start
    env = {v: "1" for v in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        cluster = LocalCluster(
            n_workers=jobs,
            threads_per_worker=1,
            processes=True,
            dashboard_address=None,
            silence_logs=logging.ERROR,
        )
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    with cluster, Client(cluster) as client:
        yield client


def _run_dask(
    client: Any, config: Config, chunks: Sequence[Chunk], solver: str
) -> Iterator[ChunkResult]:
    from dask.distributed import as_completed

    futures = [
        client.submit(
            plan_chunk, config, c, solver, pure=False, key=f"pkm-{c.name}-{uuid.uuid4().hex[:12]}"
        )
        for c in chunks
    ]
    try:
        for future in as_completed(futures):
            yield future.result()
    finally:
        client.cancel(futures)
