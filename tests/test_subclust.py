"""Subtractive clustering (SPEC §7): MATLAB ``subclust`` semantics.

Cross-checks against a literal, loop-by-loop transcription of MATLAB's algorithm written
here (pairwise potentials, the accept / gray-zone / reject rules), recovery of well-separated
blobs, and invariances (row order, block size).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pkmpipe.config import ClusterConfig
from pkmpipe.exceptions import ConfigError, DataError, NotFittedError
from pkmpipe.fuzzy import subclust
from pkmpipe.fuzzy.subclust import SubtractiveClustering, potentials


def reference_subclust(
    X: np.ndarray, radius: float, squash: float, accept: float, reject: float
) -> tuple[list[int], list[float], list[str]]:
    """MATLAB ``subclust`` in plain Python loops: chosen rows, their potentials, the decisions."""
    rows = [[float(v) for v in row] for row in X]
    n, d = len(rows), len(rows[0])
    lo = [min(r[q] for r in rows) for q in range(d)]
    hi = [max(r[q] for r in rows) for q in range(d)]
    Z = [[(r[q] - lo[q]) / (hi[q] - lo[q]) for q in range(d)] for r in rows]

    def dist2(i: int, j: int, scale: float) -> float:
        return sum(((Z[i][q] - Z[j][q]) / scale) ** 2 for q in range(d))

    P = [0.0] * n
    for i in range(n):
        P[i] += 1.0
        for j in range(i + 1, n):
            mu = math.exp(-4.0 * dist2(i, j, radius))
            P[i] += mu
            P[j] += mu
    p1 = max(P)
    chosen: list[int] = []
    pots: list[float] = []
    trace: list[str] = []
    while True:
        i = max(range(n), key=lambda t: (P[t], -t))  # first maximum
        pc = P[i]
        if pc <= 0.0:
            trace.append("exhausted")
            break
        ratio = pc / p1
        if chosen and not ratio > accept:
            if not ratio > reject:
                trace.append("stop")
                break
            dmin = min(math.sqrt(dist2(i, c, radius)) for c in chosen)
            if ratio + dmin < 1.0:
                trace.append("gray-reject")
                P[i] = 0.0
                continue
            trace.append("gray-accept")
        else:
            trace.append("accept")
        chosen.append(i)
        pots.append(pc)
        for j in range(n):
            P[j] = max(0.0, P[j] - pc * math.exp(-4.0 * dist2(i, j, squash * radius)))
    return chosen, pots, trace


# Ten points, MATLAB's default options: two plain accepts, then gray-zone accepts and rejects.
HAND_X = np.array(
    [
        [6.4, 2.7],
        [0.4, 0.2],
        [8.1, 9.1],
        [6.1, 7.3],
        [5.4, 9.4],
        [8.2, 0.0],
        [8.6, 0.3],
        [7.3, 1.8],
        [8.6, 5.4],
        [3.0, 4.2],
    ]
)


def test_hand_case_matches_matlab_rules_with_gray_zone_accept_and_reject() -> None:
    chosen, pots, trace = reference_subclust(HAND_X, 0.5, 1.25, 0.5, 0.15)
    assert "gray-accept" in trace
    assert "gray-reject" in trace
    sc = SubtractiveClustering(
        radius=0.5, squash_factor=1.25, accept_ratio=0.5, reject_ratio=0.15
    ).fit(HAND_X)
    assert sc.center_indices_.tolist() == chosen
    np.testing.assert_allclose(sc.potentials_, pots, rtol=1e-13)
    np.testing.assert_allclose(sc.centers_, HAND_X[chosen], rtol=0, atol=1e-12)
    span = HAND_X.max(axis=0) - HAND_X.min(axis=0)
    np.testing.assert_allclose(sc.sigmas_, 0.5 * span / math.sqrt(8.0))
    assert sc.n_clusters_ == len(chosen)


def test_paper_parameters_match_reference_on_random_data() -> None:
    # accept_ratio = 1: every centre after the first is decided in the gray zone.
    rng = np.random.default_rng(11)
    X = np.vstack([rng.normal(c, 0.15, size=(20, 3)) for c in ([0, 0, 0], [1, 1, 0], [0, 1, 1])])
    chosen, pots, trace = reference_subclust(X, 0.9, 0.5, 1.0, 0.7)
    assert trace[0] == "accept"
    assert set(trace[1:-1]) <= {"gray-accept", "gray-reject"}
    sc = SubtractiveClustering.from_config(ClusterConfig()).fit(X)
    assert sc.center_indices_.tolist() == chosen
    np.testing.assert_allclose(sc.potentials_, pots, rtol=1e-12)


def identity_rtol(Z: np.ndarray) -> float:
    """The documented relative precision of ``potentials``: ``16 eps max_i |z_i - mean|^2``."""
    return 16 * np.finfo(float).eps * float(np.max(np.sum((Z - Z.mean(axis=0)) ** 2, axis=1)))


def direct_potentials(Z: np.ndarray) -> np.ndarray:
    """``sum_j exp(-4 sum_q (z_iq - z_jq)^2)`` by the direct formula, correctly rounded sums."""
    d2 = np.sum((Z[:, None, :] - Z[None, :, :]) ** 2, axis=2)
    return np.array([math.fsum(row) for row in np.exp(-4.0 * d2)])


# block size x tile: n = 37 is no multiple of either; (5, 64): 8 row blocks of 5 against column
# tiles of 13 (a partial one at the end); (16, 2**18): 3 blocks, one tile each; (64, 2**18):
# n smaller than one block; (1, 8): single rows.
TILINGS = [(5, 64), (16, 2**18), (64, 2**18), (1, 8)]


@pytest.mark.parametrize(("block_size", "tile"), TILINGS)
def test_potentials_equal_direct_pairwise_sum(
    block_size: int, tile: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(subclust, "_TILE", tile)
    rng = np.random.default_rng(2)
    # spread so that every pair counts (exp(-4 d^2) >= exp(-3)): a pair missed or counted
    # twice moves a potential by more than 0.1 %
    Z = rng.uniform(0, 0.5, size=(37, 3))
    np.testing.assert_allclose(
        potentials(Z, block_size=block_size), direct_potentials(Z), rtol=1e-14
    )
    # wide spread (the nearest pairs dominate)
    Z = rng.uniform(0, 2, size=(37, 3))
    np.testing.assert_allclose(
        potentials(Z, block_size=block_size), direct_potentials(Z), rtol=1e-14
    )


@pytest.mark.parametrize(("block_size", "tile"), TILINGS)
def test_potentials_count_duplicate_points_exactly(
    block_size: int, tile: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # groups of identical points, far apart (exp(-4 * 16) < 1e-27): P = group size
    monkeypatch.setattr(subclust, "_TILE", tile)
    sizes = [1, 2, 5, 13, 16]
    corners = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0], [8.0, 2.0]])
    Z = np.repeat(corners, sizes, axis=0)
    Z = Z[np.random.default_rng(3).permutation(len(Z))]
    expect = np.array([sizes[int(np.argmin(np.sum((corners - z) ** 2, axis=1)))] for z in Z])
    assert identity_rtol(Z) < 2e-13  # a point missed or counted twice: 1/16 at least
    np.testing.assert_allclose(potentials(Z, block_size=block_size), expect, rtol=identity_rtol(Z))


@pytest.mark.parametrize("radius", [0.9, 0.3, 0.1])
def test_potentials_precision_far_from_the_mean_and_duplicates(radius: float) -> None:
    # worst case of the |a|^2 + |b|^2 - 2 a.b identity: near-identical points far from the
    # mean (two tight groups in opposite corners of the unit box), and duplicates; the error
    # stays within the documented relative 16 eps max_i |z_i - mean|^2
    rng = np.random.default_rng(6)
    corners = np.vstack([rng.uniform(0, 0.01, (150, 7)), 1 - rng.uniform(0, 1e-6, (150, 7))])
    dups = rng.uniform(0, 1, (300, 7))
    dups[:100] = dups[0]
    for X in (corners, dups):
        Z = X / radius
        err = np.max(np.abs(potentials(Z, block_size=64) / direct_potentials(Z) - 1.0))
        assert err <= identity_rtol(Z)


def test_potentials_are_bit_identical_from_run_to_run() -> None:
    Z = np.random.default_rng(7).uniform(0, 1.2, size=(3000, 7))
    first = potentials(Z, block_size=256)
    np.testing.assert_array_equal(potentials(Z, block_size=256), first)
    # a copy at another address (alignment) gives the same bits
    buf = np.empty(Z.size + 1)
    Zm = buf[1:].reshape(Z.shape)
    Zm[:] = Z
    np.testing.assert_array_equal(potentials(Zm, block_size=256), first)


def test_recovers_centres_of_well_separated_blobs() -> None:
    rng = np.random.default_rng(5)
    truth = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 5.0], [0.0, 10.0, 10.0], [10.0, 10.0, 0.0]])
    X = np.vstack([rng.normal(c, 0.4, size=(150, 3)) for c in truth])
    sc = SubtractiveClustering(
        radius=0.3, squash_factor=1.25, accept_ratio=0.5, reject_ratio=0.15
    ).fit(X)
    assert sc.n_clusters_ == 4
    d = np.linalg.norm(sc.centers_[:, None, :] - truth[None], axis=2)
    assert sorted(np.argmin(d, axis=1).tolist()) == [0, 1, 2, 3]  # one centre per blob
    assert np.max(np.min(d, axis=1)) < 0.35  # near the blob mean (std 0.4 per axis)
    # every blob's points are assigned to their own centre
    labels = sc.predict(X).reshape(4, 150)
    assert all(len(set(row.tolist())) == 1 for row in labels)


def test_row_order_does_not_change_the_centres() -> None:
    rng = np.random.default_rng(8)
    X = rng.uniform(-3, 3, size=(400, 4))
    perm = rng.permutation(len(X))
    a = SubtractiveClustering(radius=0.6).fit(X)
    b = SubtractiveClustering(radius=0.6).fit(X[perm])
    assert a.n_clusters_ == b.n_clusters_ > 1
    np.testing.assert_allclose(b.centers_, a.centers_, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b.potentials_, a.potentials_, rtol=1e-12)
    assert perm[b.center_indices_].tolist() == a.center_indices_.tolist()


@pytest.mark.parametrize("block_size", [1, 7, 64, 10_000])
def test_block_size_does_not_change_the_result(block_size: int) -> None:
    # the block size decides which of (i, j), (j, i) is evaluated and the order of the sums:
    # the same centres, potentials equal within the precision of potentials (not bit for bit)
    rng = np.random.default_rng(9)
    X = rng.normal(size=(300, 3))
    ref = SubtractiveClustering(radius=0.5, block_size=300).fit(X)
    sc = SubtractiveClustering(radius=0.5, block_size=block_size).fit(X)
    Z = (X - X.min(0)) / (X.max(0) - X.min(0)) / 0.5  # what fit() passes to potentials
    rtol = 2 * identity_rtol(Z)
    assert rtol < 5e-14
    np.testing.assert_array_equal(sc.center_indices_, ref.center_indices_)
    np.testing.assert_allclose(sc.potentials_, ref.potentials_, rtol=rtol)
    np.testing.assert_allclose(
        potentials(Z, block_size=block_size), potentials(Z, block_size=300), rtol=rtol
    )


def test_given_bounds_normalize_and_clip() -> None:
    X = np.array([[0.0, 0.0], [0.1, 0.1], [5.0, 5.0], [20.0, -9.0]])
    sc = SubtractiveClustering(radius=0.3, bounds=[[0.0, 0.0], [10.0, 10.0]]).fit(X)
    np.testing.assert_array_equal(sc.bounds_, [[0.0, 0.0], [10.0, 10.0]])
    np.testing.assert_allclose(sc.sigmas_, 0.3 * 10.0 / math.sqrt(8.0))
    # the outlier is clipped onto the box corner (10, 0) before becoming a centre
    assert sc.centers_.min() >= 0.0
    assert sc.centers_.max() <= 10.0


def test_per_dimension_radii() -> None:
    rng = np.random.default_rng(4)
    X = rng.uniform(0, 1, size=(60, 2))
    sc = SubtractiveClustering(radius=[0.3, 0.6]).fit(X)
    span = X.max(axis=0) - X.min(axis=0)
    np.testing.assert_allclose(sc.sigmas_, np.array([0.3, 0.6]) * span / math.sqrt(8.0))
    with pytest.raises(ConfigError, match="radius has 3 values"):
        SubtractiveClustering(radius=[0.3, 0.6, 0.1]).fit(X)


def test_failure_paths() -> None:
    with pytest.raises(NotFittedError, match="not fitted"):
        SubtractiveClustering().predict(np.zeros((2, 2)))
    with pytest.raises(DataError, match="dimension 1 has no extent"):
        SubtractiveClustering().fit(np.array([[0.0, 1.0], [1.0, 1.0]]))
    with pytest.raises(DataError, match="expected \\(n, d\\)"):
        SubtractiveClustering().fit(np.zeros(5))
    with pytest.raises(DataError, match="NaN"):
        SubtractiveClustering().fit(np.array([[0.0, np.nan], [1.0, 1.0]]))
    with pytest.raises(ConfigError, match=r"reject_ratio = 0\.9 must not exceed"):
        SubtractiveClustering(accept_ratio=0.5, reject_ratio=0.9).fit(np.eye(3))
    with pytest.raises(ConfigError, match="squash_factor"):
        SubtractiveClustering(squash_factor=0.0).fit(np.eye(3))
