"""Start/goal pairs and the split by trajectory (SPEC §6), and reading a ``--pairs`` file.

The drawing rule is re-implemented here from the SPEC text (scalar draws, one at a time), not
from the package's code, and the two must agree bit for bit.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pkmpipe.config import Config, WorkspaceConfig
from pkmpipe.dataset.pairs import (
    check_pairs,
    draw_pairs,
    pairs_hash,
    read_pairs,
    split_counts,
    split_labels,
)
from pkmpipe.exceptions import DataError

WS = WorkspaceConfig()


def spec_pairs(
    n: int, seed: int, ws: WorkspaceConfig, min_distance: float
) -> tuple[np.ndarray, int]:
    """SPEC §6, literally: default_rng(seed); per pair x0, y0, xT, yT uniform in the box; a pair
    closer than min_distance is redrawn whole. Also returns how many pairs were redrawn."""
    rng = np.random.default_rng(seed)
    out, redrawn = [], 0
    while len(out) < n:
        x0 = rng.uniform(ws.x_min, ws.x_max)
        y0 = rng.uniform(ws.y_min, ws.y_max)
        xT = rng.uniform(ws.x_min, ws.x_max)
        yT = rng.uniform(ws.y_min, ws.y_max)
        if math.hypot(xT - x0, yT - y0) < min_distance:
            redrawn += 1
            continue
        out.append((x0, y0, xT, yT))
    return np.array(out), redrawn


@pytest.mark.parametrize(("seed", "min_distance"), [(2024, 0.2), (7, 0.2), (3, 0.9)])
def test_draw_pairs_follows_the_spec_rule_exactly(seed: int, min_distance: float) -> None:
    expected, redrawn = spec_pairs(300, seed, WS, min_distance)
    got = draw_pairs(300, seed, WS, min_distance)
    assert got.shape == (300, 4)
    assert got.dtype == np.float64
    np.testing.assert_array_equal(got, expected)
    assert redrawn > 0  # the redraw branch was exercised
    assert np.all(np.hypot(got[:, 2] - got[:, 0], got[:, 3] - got[:, 1]) >= min_distance)
    assert np.all((got[:, [0, 2]] >= WS.x_min) & (got[:, [0, 2]] <= WS.x_max))
    assert np.all((got[:, [1, 3]] >= WS.y_min) & (got[:, [1, 3]] <= WS.y_max))


def test_draw_pairs_prefix_does_not_depend_on_n() -> None:
    np.testing.assert_array_equal(draw_pairs(5, 11, WS), draw_pairs(50, 11, WS)[:5])
    assert draw_pairs(0, 11, WS).shape == (0, 4)


def test_draw_pairs_rejects_an_impossible_min_distance() -> None:
    with pytest.raises(DataError, match=r"min_distance = 5.0 cannot be met"):
        draw_pairs(3, 0, WS, 5.0)


def test_split_by_trajectory_80_10_10_reproducible() -> None:
    labels = split_labels(200, 2024, 0.8, 0.1)
    assert labels.shape == (200,)
    values, counts = np.unique(labels, return_counts=True)
    assert dict(zip(values.tolist(), counts.tolist(), strict=True)) == {
        "train": 160,
        "test": 20,
        "check": 20,
    }
    np.testing.assert_array_equal(labels, split_labels(200, 2024, 0.8, 0.1))
    other = split_labels(200, 2025, 0.8, 0.1)
    assert not np.array_equal(labels, other)
    # a permutation, not a block split: every part of the index range has training trajectories
    assert all((labels[i : i + 50] == "train").sum() > 20 for i in range(0, 200, 50))


def test_split_counts_round_and_give_the_rest_to_checking() -> None:
    assert split_counts(200, 0.8, 0.1) == (160, 20, 20)
    assert split_counts(7, 0.8, 0.1) == (6, 1, 0)
    assert split_counts(1, 0.8, 0.1) == (1, 0, 0)
    assert split_counts(10, 0.5, 0.5) == (5, 5, 0)


def test_split_is_independent_of_the_pair_stream() -> None:
    """The split comes from a child seed: drawing pairs does not shift it, and vice versa."""
    cfg = Config().dataset
    a = split_labels(20, cfg.seed)
    draw_pairs(20, cfg.seed, WS)
    np.testing.assert_array_equal(a, split_labels(20, cfg.seed))


def test_pairs_hash_identifies_the_pairs() -> None:
    p = draw_pairs(10, 1, WS)
    q = p.copy()
    q[3, 2] = np.nextafter(q[3, 2], 1.0)
    assert pairs_hash(p) == pairs_hash(p.copy())
    assert pairs_hash(p) != pairs_hash(q)
    assert pairs_hash(p) != pairs_hash(p[:9])


# --- --pairs files -----------------------------------------------------------------------------


def write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_read_pairs_csv_and_parquet(tmp_path: Path) -> None:
    p = draw_pairs(4, 5, WS)
    lines = ["x0,y0,xT,yT,comment"] + [",".join(repr(float(v)) for v in row) + ",ok" for row in p]
    got = read_pairs(write_csv(tmp_path / "p.csv", "\n".join(lines) + "\n"), WS)
    np.testing.assert_array_equal(got, p)
    table = pa.table({"yT": p[:, 3], "xT": p[:, 2], "y0": p[:, 1], "x0": p[:, 0]})
    pq.write_table(table, tmp_path / "p.parquet")
    np.testing.assert_array_equal(read_pairs(tmp_path / "p.parquet", WS), p)
    ints = pa.table({"x0": [0], "y0": [-1], "xT": [0], "yT": [-1]})  # integers are numbers
    pq.write_table(ints, tmp_path / "i.parquet")
    np.testing.assert_array_equal(read_pairs(tmp_path / "i.parquet", WS), [[0, -1, 0, -1]])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("x0,y0,xT\n0,-1,0.5\n", r"missing column\(s\) yT; the file needs columns x0, y0, xT, yT"),
        (
            "x0,y0,xT,yT\n0,-1,0.5,-1.2\n0,abc,0.5,-1.2\n",
            r"row 2, column y0: value 'abc' is not a number; expected y0 in \[-1.72, -0.72\] m",
        ),
        (
            "x0,y0,xT,yT\n0,-1,nan,-1.2\n",
            r"row 1, column xT: value is missing \(NaN\); expected a number in \[-0.8, 0.8\] m",
        ),
        ("x0,y0,xT,yT\n0,-1,0.5,\n", r"row 1, column yT: value is missing \(NaN\)"),
        (
            "x0,y0,xT,yT\n0,-1,0.5,-1.2\n0,-1,0.95,-1.2\n",
            r"row 2, column xT: value 0.95 is outside the workspace; allowed: xT in \[-0.8, 0.8\] m",
        ),
        ("x0,y0,xT,yT\n", r"no rows"),
    ],
)
def test_read_pairs_errors_name_row_column_value_and_range(
    tmp_path: Path, text: str, match: str
) -> None:
    with pytest.raises(DataError, match=match):
        read_pairs(write_csv(tmp_path / "p.csv", text), WS)


def test_read_pairs_parquet_errors(tmp_path: Path) -> None:
    pq.write_table(
        pa.table(
            {"x0": [0.1, 0.2], "y0": [-1.0, float("nan")], "xT": [0.0, 0.0], "yT": [-1.5, -1.5]}
        ),
        tmp_path / "nan.parquet",
    )
    with pytest.raises(DataError, match=r"row 2, column y0: value is missing \(NaN\)"):
        read_pairs(tmp_path / "nan.parquet", WS)
    pq.write_table(
        pa.table({"x0": ["0.1"], "y0": ["-2.0"], "xT": ["0"], "yT": ["-1"]}),
        tmp_path / "text.parquet",
    )
    with pytest.raises(DataError, match=r"row 1, column y0: value -2.0 is outside the workspace"):
        read_pairs(tmp_path / "text.parquet", WS)
    pq.write_table(
        pa.table({"x0": [True], "y0": [-1.0], "xT": [0.0], "yT": [-1.0]}), tmp_path / "bool.parquet"
    )
    with pytest.raises(DataError, match=r"row 1, column x0: value True is not a number"):
        read_pairs(tmp_path / "bool.parquet", WS)


def test_read_pairs_bad_files(tmp_path: Path) -> None:
    with pytest.raises(DataError, match=r"file not found"):
        read_pairs(tmp_path / "absent.csv", WS)
    with pytest.raises(DataError, match=r"unknown format '.txt'; allowed: .csv, .parquet"):
        read_pairs(write_csv(tmp_path / "p.txt", "x0\n"), WS)
    (tmp_path / "bad.parquet").write_bytes(b"not parquet at all")
    with pytest.raises(DataError, match=r"not a readable Parquet file \(Parquet magic bytes"):
        read_pairs(tmp_path / "bad.parquet", WS)


def test_check_pairs_refuses_duplicates_and_short_moves_naming_the_rows() -> None:
    good = [[0.0, -1.0, 0.3, -1.5], [0.3, -1.5, 0.0, -1.0]]  # a move and its return: distinct
    np.testing.assert_array_equal(check_pairs(good, WS, 0.2), good)
    with pytest.raises(
        DataError,
        match=r"^src: rows 2 and 4 are the same move \(0\.1, -1\.1, "
        r"0\.4, -1\.6\); each pair must appear once",
    ):
        check_pairs(
            [good[0], [0.1, -1.1, 0.4, -1.6], good[1], [0.1, -1.1, 0.4, -1.6]], WS, 0.2, "src"
        )
    with pytest.raises(
        DataError,
        match=r"row 2: start and goal are 0 m apart, closer than "
        r"dataset\.min_distance = 0\.2 m; lower dataset\.min_distance",
    ):
        check_pairs([good[0], [0.0, -1.0, 0.0, -1.0]], WS, 0.2)
    with pytest.raises(
        DataError, match=r"row 1: start and goal are 0\.1 m apart, .*\(and 1 more row\)"
    ):
        check_pairs([[0.0, -1.0, 0.1, -1.0], [0.2, -1.0, 0.3, -1.0]], WS, 0.2)
    assert check_pairs([[0.0, -1.0, 0.0, -1.0]], WS, 0.0).shape == (1, 4)  # allowed at 0
    with pytest.raises(DataError, match=r"shape \(3,\); expected \(n, 4\)"):
        check_pairs([0.0, 1.0, 2.0], WS)
    with pytest.raises(DataError, match="not an array of numbers"):
        check_pairs([["a", "b", "c", "d"]], WS)
    with pytest.raises(DataError, match=r"row 1, column yT: value inf is not a finite number"):
        check_pairs([[0.0, -1.0, 0.3, math.inf]], WS)
    with pytest.raises(DataError, match=r"row 1, column x0: value 2\.0 is outside the workspace"):
        check_pairs([[2.0, -1.0, 0.3, -1.5]], WS)


def test_read_pairs_applies_min_distance_and_duplicates(tmp_path: Path) -> None:
    text = "x0,y0,xT,yT\n0,-1,0.3,-1.5\n0.1,-1,0.5,-1.2\n0,-1,0.3,-1.5\n"
    with pytest.raises(DataError, match=r"--pairs .*p\.csv: rows 1 and 3 are the same move"):
        read_pairs(write_csv(tmp_path / "p.csv", text), WS, 0.2)
    with pytest.raises(DataError, match=r"--pairs .*q\.csv: row 1: start and goal are 0 m apart"):
        read_pairs(write_csv(tmp_path / "q.csv", "x0,y0,xT,yT\n0,-1,0,-1\n"), WS, 0.2)
    with pytest.raises(DataError, match=r"--pairs .*: is a directory"):
        read_pairs(tmp_path, WS)
