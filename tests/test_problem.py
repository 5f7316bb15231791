"""The planning problem (SPEC §4): passage indices by arc length, the circle, validation."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pkmpipe.config import Config
from pkmpipe.exceptions import ConfigError
from pkmpipe.ocp.problem import (
    CIRCLE_START,
    PAPER_GOAL,
    PAPER_PASSAGES,
    PAPER_START,
    arc_length_indices,
    circle_passages,
    make_problem,
)

# --- arc-length indices -----------------------------------------------------------------------


def test_arc_length_indices_on_a_line_by_hand():
    # lengths 1, 2, 1 (total 4), N = 8: k = round(8 * 1/4) = 2, round(8 * 3/4) = 6
    assert arc_length_indices((0.0, 0.0), [(1.0, 0.0), (3.0, 0.0)], (4.0, 0.0), 8) == (2, 6)


def test_arc_length_indices_bent_polyline_by_hand():
    # 3-4-5 legs: lengths 5 and 5 (total 10); N = 20 -> k = round(20 * 5 / 10) = 10
    assert arc_length_indices((0.0, 0.0), [(3.0, 4.0)], (6.0, 0.0), 20) == (10,)
    # lengths 5, 10 (total 15); N = 20: round(20 * 5 / 15) = round(6.67) = 7
    assert arc_length_indices((0.0, 0.0), [(3.0, 4.0)], (9.0, -4.0), 20) == (7,)


def test_arc_length_indices_of_the_paper_passages():
    # segment lengths sqrt(0.58), 0.5, sqrt(0.02), sqrt(0.40); cumulative 0.7616, 1.2616, 1.4030
    # of 2.0355: 20 s / S = 7.48, 12.40, 13.79
    assert arc_length_indices(PAPER_START, PAPER_PASSAGES, PAPER_GOAL, 20) == (7, 12, 14)
    # the even spread SPEC §4 warns about would be (5, 10, 15)
    assert make_problem(Config(), passages=PAPER_PASSAGES).passage_indices == (7, 12, 14)


def test_arc_length_indices_pushed_off_the_ends_and_apart():
    # two passages near the start round to 0, 0: made 1, 2
    assert arc_length_indices((0.0, 0.0), [(0.01, 0.0), (0.02, 0.0)], (1.0, 0.0), 10) == (1, 2)
    # two near the goal round to 10, 10: made 8, 9 (inside 1 … N-1)
    assert arc_length_indices((0.0, 0.0), [(0.99, 0.0), (0.995, 0.0)], (1.0, 0.0), 10) == (8, 9)
    # a passage at the start itself: index 1, not 0
    assert arc_length_indices((0.0, 0.0), [(0.0, 0.0)], (1.0, 0.0), 10) == (1,)


def test_arc_length_indices_fill_every_interior_sample():
    pts = [(0.001 * (i + 1), 0.0) for i in range(4)]
    assert arc_length_indices((0.0, 0.0), pts, (1.0, 0.0), 5) == (1, 2, 3, 4)


def test_arc_length_indices_none():
    assert arc_length_indices((0.0, 0.0), [], (1.0, 0.0), 20) == ()


def test_too_many_passages_is_an_error():
    pts = [(0.1 * i, 0.0) for i in range(5)]
    with pytest.raises(ConfigError, match=r"5 passages need at least 6 periods; problem.N = 5"):
        arc_length_indices((0.0, 0.0), pts, (1.0, 0.0), 5)


@settings(max_examples=200, deadline=None)
@given(
    N=st.integers(2, 40),
    pts=st.lists(
        st.tuples(st.floats(-1, 1, allow_nan=False), st.floats(-1, 1, allow_nan=False)),
        min_size=3,
        max_size=12,
    ),
)
def test_arc_length_indices_strictly_increasing_inside(N, pts):
    start, *passages, goal = pts
    if len(passages) > N - 1:
        return
    k = arc_length_indices(start, passages, goal, N)
    assert len(k) == len(passages)
    assert all(1 <= i <= N - 1 for i in k)
    assert all(b > a for a, b in itertools.pairwise(k))


# --- circle -----------------------------------------------------------------------------------


@pytest.mark.parametrize("N", [20, 8])
def test_circle_passages_geometry(N):
    pts, idx = circle_passages(N)
    assert idx == tuple(range(1, N))
    assert len(pts) == N - 1
    prev = 0.0
    for k, (x, y) in zip(idx, pts, strict=True):
        dx, dy = x - 0.0, y - (-1.4)
        assert math.hypot(dx, dy) == pytest.approx(0.2, abs=1e-15)
        ang = math.atan2(dy, dx) % (2 * math.pi)
        assert ang == pytest.approx(2 * math.pi * k / N, abs=1e-12)
        assert ang > prev  # counter-clockwise
        prev = ang
    assert CIRCLE_START == (0.2, -1.4)
    # the first passage is a step of 2 pi / N counter-clockwise (upward) from the start
    assert pts[0][1] > -1.4


def test_circle_problem_builds():
    cfg = Config()
    pts, idx = circle_passages(cfg.problem.N)
    p = make_problem(cfg, CIRCLE_START, CIRCLE_START, pts, idx)
    assert p.start == p.goal == (0.2, -1.4)
    assert p.passage_indices == tuple(range(1, 20))


# --- make_problem -----------------------------------------------------------------------------


def test_make_problem_defaults_are_the_paper_case():
    p = make_problem(Config())
    assert p.start == (-0.7, -1.1)
    assert p.goal == (0.7, -1.6)
    assert p.passages == ()
    assert p.passage_indices == ()
    assert p.N == 20
    assert p.fixed_period is None
    assert make_problem(Config(), energy_only=True).fixed_period == pytest.approx(0.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start": (0.9, -1.0)}, r"start = \(0\.9, -1\.0\) is outside the workspace"),
        ({"start": (0.0, -0.5)}, r"start = \(0\.0, -0\.5\) is outside the workspace"),
        ({"goal": (0.0, -1.8)}, r"goal = \(0\.0, -1\.8\) is outside the workspace"),
        ({"goal": (-0.81, -1.0)}, r"goal = \(-0\.81, -1\.0\) is outside the workspace"),
        (
            {"passages": [(0.0, -1.4), (1.0, -1.0)]},
            r"passage 2 = \(1\.0, -1\.0\) is outside the workspace",
        ),
        ({"start": (0.0, math.nan)}, r"start = \(0\.0, nan\) must be finite"),
        ({"start": (0.0, -1.0, 3.0)}, r"start = \[0\.0, -1\.0, 3\.0\] must be two numbers"),
        (
            {"passages": PAPER_PASSAGES, "passage_indices": (5, 10)},
            r"passage_indices has 2 entries for 3 passages",
        ),
        (
            {"passages": PAPER_PASSAGES, "passage_indices": (5, 5, 15)},
            r"passage_indices = \[5, 5, 15\] must be strictly increasing in 1 … 19",
        ),
        (
            {"passages": PAPER_PASSAGES, "passage_indices": (0, 5, 15)},
            r"passage_indices = \[0, 5, 15\] must be strictly increasing",
        ),
        (
            {"passages": PAPER_PASSAGES, "passage_indices": (5, 10, 20)},
            r"passage_indices = \[5, 10, 20\] must be strictly increasing",
        ),
    ],
)
def test_make_problem_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        make_problem(Config(), **kwargs)


def test_workspace_message_names_the_box():
    with pytest.raises(ConfigError, match=r"x in \[-0\.8, 0\.8\], y in \[-1\.72, -0\.72\] m"):
        make_problem(Config(), start=(0.9, -1.0))


def test_workspace_edge_is_inside():
    p = make_problem(Config(), start=(-0.8, -1.72), goal=(0.8, -0.72))
    assert p.start == (-0.8, -1.72)


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        # T_max / N = 20 / 20 = 1.0 s > h_max = 0.7 s
        (["limits.T_max=20"], r"energy-only periods T_max / N = 1 s lie outside"),
        # T_max / N = 0.08 / 20 = 0.004 s < h_min = 0.005 s
        (["limits.T_max=0.08"], r"energy-only periods T_max / N = 0\.004 s lie outside"),
    ],
)
def test_energy_only_period_outside_bounds(overrides, match):
    cfg = Config().with_overrides(overrides)
    with pytest.raises(ConfigError, match=match):
        make_problem(cfg, energy_only=True)
    # the time-energy problem with the same config is fine
    make_problem(cfg)


def test_explicit_indices_are_kept():
    p = make_problem(Config(), passages=PAPER_PASSAGES, passage_indices=[5, 10, 15])
    assert p.passage_indices == (5, 10, 15)
    assert p.passages == PAPER_PASSAGES


def test_structure_groups_like_problems():
    cfg = Config()
    a = make_problem(cfg, (0.0, -1.0), (0.3, -1.2))
    b = make_problem(cfg, (-0.5, -1.5), (0.6, -0.8))
    assert a.structure == b.structure
    assert make_problem(cfg, energy_only=True).structure != a.structure
    assert make_problem(cfg.with_overrides(["machine.m_ee=250"])).structure != a.structure
