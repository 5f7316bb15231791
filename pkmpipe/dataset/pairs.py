"""Start/goal pairs of the data set (SPEC §6) and the split by trajectory.

Pairs are an ``(n, 2 d)`` float64 array, the start pose then the goal pose in the machine's
``d`` task coordinates (columns ``x0, y0, xT, yT`` for a planar machine,
:func:`pkmpipe.machine.names.pair_columns`). Random pairs follow the SPEC rule exactly, so any
implementation of it draws the same pairs from the same seed; a user can instead plan the pairs
of a CSV or Parquet file (:func:`read_pairs`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pkmpipe.artifacts import sha256_bytes
from pkmpipe.config import Config, DatasetConfig, WorkspaceConfig
from pkmpipe.exceptions import DataError, shown
from pkmpipe.machine import names

if TYPE_CHECKING:
    import pyarrow as pa

SPLITS = ("train", "test", "check")

#: Spawn key of the split's child seed (``SeedSequence(seed, spawn_key=(SPLIT_KEY,))``); the
#: pairs themselves use ``default_rng(seed)``, the root of the same seed tree.
SPLIT_KEY = 0


def draw_pairs(
    n: int,
    seed: int,
    workspace: WorkspaceConfig,
    min_distance: float = 0.2,
    admissible: Callable[[np.ndarray], np.ndarray] | None = None,
) -> np.ndarray:
    """``n`` random start/goal pairs, ``(n, 2 d)``: start then goal pose (``x0, y0, xT, yT``).

    SPEC §6: ``numpy.random.default_rng(seed)``; per pair ``2 d`` uniform draws in the order of
    the columns inside the workspace box; a pair whose start and goal are closer than
    ``min_distance`` (Euclidean in the task coordinates) is redrawn whole, and so is a pair with
    an end that ``admissible`` (poses ``(2, d)`` -> bool ``(2,)``) refuses: the machine's
    singular zone (:func:`admissible_ends`). The first ``m`` pairs do not depend on ``n``.
    """
    if n < 0:
        raise DataError(f"n = {n} pairs is not allowed: it must be >= 0")
    lower, upper = np.asarray(workspace.lower), np.asarray(workspace.upper)
    d = lower.size
    width = math.hypot(*(upper - lower))
    if min_distance >= width:
        raise DataError(
            f"dataset.min_distance = {min_distance} cannot be met: the workspace diagonal is "
            f"{width:.4f}"
        )
    rng = np.random.default_rng(seed)
    low = np.concatenate([lower, lower])
    high = np.concatenate([upper, upper])
    pairs = np.empty((n, 2 * d))
    for i in range(n):
        while True:
            p = rng.uniform(low, high)  # 2 d draws, in the order of the columns
            if math.hypot(*(p[d:] - p[:d])) >= min_distance and (
                admissible is None or bool(np.all(admissible(p.reshape(2, d))))
            ):
                break
        pairs[i] = p
    return pairs


@dataclass(frozen=True)
class AdmissibleEnds:
    """The ends of a move ``config`` admits: called on poses ``(k, d)``, bool ``(k,)``:
    reachable and conditioned in the machine's assembly mode
    (:func:`pkmpipe.machine.workspace.admissible`); :meth:`reason` says why one is not. On the
    paper's machine at its defaults every pose of the box is, so the pairs are SPEC §6's."""

    config: Config

    def __call__(self, X: np.ndarray) -> np.ndarray:
        from pkmpipe.machine.workspace import admissible

        return np.asarray(admissible(self.config.machine, X, self.config.limits.kappa_max))

    def reason(self, x: np.ndarray) -> str:
        """Why pose ``x`` ``(d,)`` is refused, as the end of a sentence about it."""
        from pkmpipe.machine.workspace import inadmissible_reason

        lim = self.config.limits
        # the kappa_min of a problem's poses does not apply to the pairs of a data set
        return inadmissible_reason(self.config.machine, x, 0.0, lim.kappa_max) or (
            "lies in the machine's singular zone"
        )


def admissible_ends(config: Config) -> AdmissibleEnds:
    """The ends of a move ``config`` admits (:class:`AdmissibleEnds`)."""
    return AdmissibleEnds(config)


def split_counts(n: int, train_fraction: float, test_fraction: float) -> tuple[int, int, int]:
    """Numbers of training, testing and checking trajectories (rounded; checking gets the rest)."""
    n_train = min(n, round(train_fraction * n))
    n_test = min(n - n_train, round(test_fraction * n))
    return n_train, n_test, n - n_train - n_test


def split_labels(
    n: int, seed: int, train_fraction: float = 0.8, test_fraction: float = 0.1
) -> np.ndarray:
    """Split label (``train``/``test``/``check``) of each of ``n`` trajectories, shape ``(n,)``.

    By trajectory, never by row; a random permutation from the child seed
    ``SeedSequence(seed, spawn_key=(SPLIT_KEY,))``, so it is reproducible and independent of the
    pair draws. Counts: :func:`split_counts`.
    """
    n_train, n_test, _ = split_counts(n, train_fraction, test_fraction)
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SPLIT_KEY,)))
    order = rng.permutation(n)
    labels = np.full(n, SPLITS[2], dtype=object)
    labels[order[:n_train]] = SPLITS[0]
    labels[order[n_train : n_train + n_test]] = SPLITS[1]
    return labels


def dataset_splits(n: int, dataset: DatasetConfig) -> np.ndarray:
    """:func:`split_labels` with the fractions and seed of the configuration."""
    return split_labels(n, dataset.seed, dataset.train_fraction, dataset.test_fraction)


def pairs_hash(pairs: np.ndarray) -> str:
    """SHA-256 (16 hex digits) of the pairs' float64 bytes: identifies the planned moves."""
    a = np.ascontiguousarray(pairs, dtype="<f8")
    return sha256_bytes(a.shape[0].to_bytes(8, "little") + a.tobytes())[:16]


def check_pairs(
    pairs: object,
    workspace: WorkspaceConfig,
    min_distance: float = 0.0,
    source: str = "pairs",
    admissible: Callable[[np.ndarray], np.ndarray] | None = None,
    unit: str = "m",
    distinct: bool = False,
) -> np.ndarray:
    """``pairs`` as an ``(n, 2 d)`` float64 array of distinct moves the data set can hold
    (columns ``names.pair_columns`` of the box's coordinates: ``x0, y0, xT, yT``).

    Raises :class:`DataError` naming ``source`` and the rows (1-based) for: a shape other than
    ``(n, 2 d)`` with ``n >= 1``, a non-finite value or a point outside the workspace, two equal
    rows (the same move would be planned twice, and could sit in two splits), or a start and
    goal closer than ``min_distance`` (``dataset.min_distance``, as random pairs; ``unit``
    names the task coordinates' unit in the message), or an end
    that ``admissible`` (:func:`admissible_ends`) refuses: in the machine's singular zone; with
    ``distinct``, a start equal to its goal (a planner of moves between two poses needs two).
    """
    columns = names.pair_columns(workspace.names)
    d = workspace.n
    try:
        a = np.array(pairs, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DataError(f"{source}: not an array of numbers ({e})") from e
    if a.ndim != 2 or a.shape[1] != len(columns) or a.shape[0] == 0:
        raise DataError(
            f"{source}: shape {a.shape}; expected (n, {len(columns)}) with n >= 1, "
            f"columns {', '.join(columns)}"
        )
    bad = ~np.isfinite(a)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise DataError(
            f"{source}: row {i + 1}, column {columns[j]}: value {a[i, j]} is not a finite number"
        )
    lo = np.array(list(workspace.lower) * 2)
    hi = np.array(list(workspace.upper) * 2)
    out = (a < lo) | (a > hi)
    if out.any():
        i, j = np.argwhere(out)[0]
        raise DataError(
            f"{source}: row {i + 1}, column {columns[j]}: value {a[i, j]} is "
            f"outside the workspace; allowed: {columns[j]} in [{lo[j]}, {hi[j]}]"
        )
    if admissible is not None:
        ok = np.asarray(admissible(a.reshape(-1, d))).reshape(-1, 2)
        if not ok.all():
            i, end = np.argwhere(~ok)[0]
            x = a[i, end * d : (end + 1) * d]
            pose = ", ".join(f"{v:g}" for v in x)
            why = (
                admissible.reason(x)
                if isinstance(admissible, AdmissibleEnds)
                else "lies in the machine's singular zone (out of reach, in the other assembly "
                "mode, or kappa > limits.kappa_max)"
            )
            raise DataError(f"{source}: row {i + 1}: the {('start', 'goal')[end]} ({pose}) {why}")
    if distinct:
        same = np.flatnonzero((a[:, :d] == a[:, d:]).all(axis=1))
        if same.size:
            i = int(same[0])
            raise DataError(
                f"{source}: row {i + 1}: start and goal coincide "
                f"({', '.join(f'{v:g}' for v in a[i, :d])}); a move needs two distinct poses"
            )
    _, first, inverse = np.unique(a, axis=0, return_index=True, return_inverse=True)
    dup = np.flatnonzero(first[inverse.ravel()] != np.arange(len(a)))
    if dup.size:
        j = int(dup[0])
        i = int(first[inverse.ravel()[j]])
        raise DataError(
            f"{source}: rows {i + 1} and {j + 1} are the same move "
            f"({', '.join(f'{v:g}' for v in a[j])}); each pair must appear once (a duplicate "
            f"is planned twice, and in a data set may sit in two splits)"
        )
    dist = np.hypot.reduce(a[:, d:] - a[:, :d], axis=-1)
    short = np.flatnonzero(dist < min_distance)
    if short.size:
        i = int(short[0])
        more = short.size - 1
        rows = "" if not more else f" (and {more} more row{'s' if more > 1 else ''})"
        raise DataError(
            f"{source}: row {i + 1}: start and goal are {dist[i]:.4g} {unit} apart, closer than "
            f"dataset.min_distance = {min_distance} {unit}{rows}; lower dataset.min_distance to "
            "plan such moves"
        )
    return a


def read_pairs(
    path: Path | str,
    workspace: WorkspaceConfig,
    min_distance: float = 0.0,
    units: Sequence[str] | None = None,
    admissible: Callable[[np.ndarray], np.ndarray] | None = None,
    distinct: bool = False,
) -> np.ndarray:
    """Pairs of a CSV or Parquet file with columns ``names.pair_columns`` (``x0, y0, xT, yT``;
    others are ignored), in the units ``units`` of the task coordinates (default m).

    Returns ``(n, 2 d)`` float64. Raises :class:`DataError` naming the file, the row (1-based,
    header excluded), the column, the value and the allowed range, for a missing column, a
    non-numeric, missing or NaN value, or a point outside the workspace; and, as
    :func:`check_pairs`, for duplicate rows, a move shorter than ``min_distance`` (m), an end
    ``admissible`` refuses, or (``distinct``) a start equal to its goal.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    path = Path(path)
    columns = names.pair_columns(workspace.names)
    table = _read_table(path, columns)
    missing = [c for c in columns if c not in table.column_names]
    if missing:
        raise DataError(
            f"--pairs {path}: missing column(s) {', '.join(missing)}; the file needs columns "
            f"{', '.join(columns)} (found: {', '.join(table.column_names) or 'none'})"
        )
    if table.num_rows == 0:
        raise DataError(f"--pairs {path}: no rows; at least one pair is needed")
    d = workspace.n
    unit_of = list(units) if units is not None else ["m"] * d
    out = np.empty((table.num_rows, 2 * d))
    for j, name in enumerate(columns):
        column = table.column(name)
        values: list[object] = column.to_pylist()
        try:
            numeric = pc.cast(column, pa.float64()).to_numpy(zero_copy_only=False)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            numeric = None
        if column.type == pa.bool_():
            numeric = None
        lo, hi = workspace.lower[j % d], workspace.upper[j % d]
        unit = unit_of[j % d]
        for i, raw in enumerate(values):
            where = f"--pairs {path}: row {i + 1}, column {name}"
            value = _as_float(raw) if numeric is None else float(numeric[i])
            if value is None:
                raise DataError(
                    f"{where}: value {shown(raw)} is not a number; expected {name} in "
                    f"[{lo}, {hi}] {unit}"
                )
            if raw is None or math.isnan(value):
                raise DataError(
                    f"{where}: value is missing (NaN); expected a number in [{lo}, {hi}] {unit}"
                )
            if not lo <= value <= hi:
                text = (
                    value
                    if not isinstance(raw, str)
                    else (raw.strip() if len(raw.strip()) <= 30 else shown(raw.strip(), 30))
                )
                raise DataError(
                    f"{where}: value {text} is outside the workspace; allowed: "
                    f"{name} in [{lo}, {hi}] {unit}"
                )
            out[i, j] = value
    return check_pairs(
        out,
        workspace,
        min_distance,
        f"--pairs {path}",
        admissible,
        unit=", ".join(sorted(set(unit_of))),
        distinct=distinct,
    )


def _read_table(path: Path, columns: Sequence[str]) -> pa.Table:
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    suffix = path.suffix.lower()
    if path.is_dir():
        raise DataError(f"--pairs {path}: is a directory; expected a CSV or Parquet file")
    if suffix not in (".csv", ".parquet", ".pq"):
        raise DataError(f"--pairs {path}: unknown format {suffix!r}; allowed: .csv, .parquet")
    if not path.is_file():
        raise DataError(f"--pairs {path}: file not found")
    if suffix == ".csv":
        with path.open("rb") as f:
            head = f.read(1 << 16)
        try:
            head.decode("utf-8")
            binary = b"\x00" in head
        except UnicodeDecodeError as e:
            binary = e.start < len(head) - 4  # not a character cut at the block's end
        if binary:
            raise DataError(
                f"--pairs {path}: not a text CSV file (binary or not UTF-8 content); "
                f"expected a header line {','.join(columns)} and one pair per line"
            )
    try:
        if suffix == ".csv":
            # every column as text: values are parsed (and reported) one by one
            return pacsv.read_csv(
                path,
                convert_options=pacsv.ConvertOptions(
                    column_types={c: pa.string() for c in columns},
                    strings_can_be_null=True,
                ),
            )
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as e:
        if suffix == ".csv":
            raise DataError(f"--pairs {path}: cannot read the file ({e})") from e
        # pyarrow's text repeats the path: keep its reason only
        reason = str(e).rsplit("': ", 1)[-1]
        raise DataError(f"--pairs {path}: not a readable Parquet file ({reason})") from e


def _as_float(raw: object) -> float | None:
    """``raw`` as a float if it is a number or numeric text; ``None`` if it is not a number."""
    if raw is None:
        return math.nan
    if isinstance(raw, bool):
        return None
    if isinstance(raw, int | float):
        return float(raw)
    if isinstance(raw, str):
        text = raw.strip()
        if text.lower() in ("", "nan", "na", "null", "none"):
            return math.nan
        try:
            return float(text)
        except ValueError:
            return None
    return None
