"""Every stage through the machine interface: sizes and names from the machine, the five-bar
planned around its singular zone, bad poses refused, results re-checked independently.

The paper's machine must be untouched by all of it (its own tests pin its numbers); here the
checks are that the generic pieces reduce to it exactly, and that they work on machines with
other names, units, sizes and a singular zone (the five-bar of SPEC §12, the 6-DOF Stewart
platform for the sizes).
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from pkmpipe.ald import solve, solve_batch
from pkmpipe.config import Config, kind_config
from pkmpipe.dataset.pairs import admissible_ends, draw_pairs
from pkmpipe.dataset.schema import SAMPLES_SCHEMA, samples_schema, samples_table
from pkmpipe.evaluation.recheck import recheck
from pkmpipe.exceptions import ConfigError
from pkmpipe.machine import names
from pkmpipe.machine.workspace import admissible, straight_paths
from pkmpipe.ocp.cases import reference_cases
from pkmpipe.ocp.detour import crossing, route
from pkmpipe.ocp.initial import initial_guess
from pkmpipe.ocp.problem import make_problem
from pkmpipe.ocp.scoring import score
from pkmpipe.ocp.transcription import BatchData, Transcription
from pkmpipe.result import Status

FIVE = kind_config("five_bar")


@pytest.fixture(scope="module")
def five_bar_reference():
    """ALD on the five-bar's reference move (straight line through the high-kappa zone)."""
    ref = reference_cases(FIVE)
    return ref, solve(make_problem(FIVE, ref.start, ref.goal))


# --- names and sizes ---------------------------------------------------------------------------


def test_names_of_the_papers_machine_are_todays_columns():
    m = Config().machine
    assert names.sample_columns(m) == (
        "t",
        "x",
        "y",
        "xd",
        "yd",
        "ax",
        "ay",
        "tau1",
        "tau2",
        "tau1_end",
        "tau2_end",
        "h",
        "q1",
        "q2",
        "q1d",
        "q2d",
        "kappa",
    )
    assert names.pair_columns(m) == ("x0", "y0", "xT", "yT")
    assert names.state_goal_inputs(m) == ("x", "y", "xd", "yd", "xT", "yT")
    assert names.model_outputs(m) == ("tau1", "tau2", "h")
    assert samples_schema(m) == SAMPLES_SCHEMA
    units = names.units(m)
    assert (units["xd"], units["ax"], units["tau1"], units["xT-x"]) == ("m/s", "m/s²", "N", "m")


def test_sizes_and_names_follow_the_machine():
    stewart = kind_config("stewart")
    m = stewart.machine
    tr = Transcription(stewart, (), False)
    lay = tr.layout()
    N = stewart.problem.N
    assert lay.ineq["force"].stop - lay.ineq["force"].start == 4 * N * 6
    assert lay.ineq["workspace"].stop - lay.ineq["workspace"].start == 2 * 6 * (N - 1)
    _, (_, vhi) = tr.bounds()
    assert len(vhi) == 6
    assert vhi == (10.0,) * 3 + (25.0,) * 3  # linear, then angular acceleration limits
    cols = names.sample_columns(m)
    assert {"z", "psid", "apsi", "tau6_end", "l6", "l6d"} <= set(cols)
    assert names.units(m)["phid"] == "rad/s"
    assert names.units(FIVE.machine)["tau1"] == "N·m"
    assert names.units(FIVE.machine)["q1d"] == "rad/s"


def test_pairs_redraw_inadmissible_ends_and_stay_specs_on_the_papers_machine():
    cfg = Config()
    ws = cfg.workspace
    np.testing.assert_array_equal(
        draw_pairs(50, 3, ws, 0.2, admissible_ends(cfg)), draw_pairs(50, 3, ws, 0.2)
    )
    pairs = draw_pairs(200, 3, FIVE.workspace, 0.2, admissible_ends(FIVE))
    ends = np.concatenate([pairs[:, :2], pairs[:, 2:]])
    assert admissible(FIVE.machine, ends, FIVE.limits.kappa_max).all()
    # uniform draws would have put ends in the singular zone
    raw = draw_pairs(200, 3, FIVE.workspace, 0.2)
    raw_ends = np.concatenate([raw[:, :2], raw[:, 2:]])
    assert not admissible(FIVE.machine, raw_ends, FIVE.limits.kappa_max).all()


# --- bad poses ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("start", "pattern"),
    [
        (
            (0.0, 0.25),
            r"start = \(0\.0, 0\.25\) lies in the singular zone: the other assembly mode",
        ),
        (
            (0.0, 0.45),
            r"start = \(0\.0, 0\.45\) lies in the singular zone: kappa = [0-9.]+ > "
            r"limits\.kappa_max = 8",
        ),
        ((0.0, 1.2), r"start = \(0\.0, 1\.2\) is outside the workspace"),
    ],
)
def test_a_start_in_the_singular_zone_is_refused(start, pattern):
    with pytest.raises(ConfigError, match=pattern):
        make_problem(FIVE, start, (0.5, 0.7))


def test_an_unreachable_box_is_refused_naming_the_field():
    with pytest.raises(
        ConfigError,
        match=r"workspace box \(x in \[-0\.8, 0\.8\], y in \[-0\.3, 1\.9\]\) "
        r"is not reachable by machine\.kind = five_bar",
    ):
        FIVE.with_overrides(["workspace.y_max=1.9"])


# --- detours and the reference move ------------------------------------------------------------


def test_detours_only_where_a_straight_line_crosses_a_singularity():
    cfg = Config()
    pts = np.array([(-0.7, -1.1), (0.0, -1.4), (0.7, -1.6)])
    np.testing.assert_array_equal(route(cfg, pts), pts)  # the paper's machine: nothing changes
    a, b = np.array([-0.5, 0.2]), np.array([0.5, 0.25])  # straight through the pocket
    assert crossing(FIVE, a, b)
    path = route(FIVE, [a, b])
    assert len(path) > 2
    np.testing.assert_array_equal(path[[0, -1]], [a, b])
    lines = np.concatenate(
        [straight_paths(np.concatenate([p, q])[None])[0] for p, q in itertools.pairwise(path)]
    )
    assert admissible(FIVE.machine, lines, FIVE.limits.kappa_max).all()


def test_the_reference_move_is_infeasible_in_a_straight_line_and_ald_routes_around(
    five_bar_reference,
):
    ref, result = five_bar_reference
    line = straight_paths(np.concatenate([ref.start, ref.goal])[None])[0]
    kappa_line = FIVE.machine.condition_number(line)
    assert kappa_line.max() > 1.5 * FIVE.limits.kappa_max  # the straight line is infeasible
    assert FIVE.machine.inverse_condition_number(line).min() > 0  # in the assembly mode
    h0, _ = initial_guess(make_problem(FIVE, ref.start, ref.goal))
    assert h0.shape == (FIVE.problem.N,)
    assert result.initial.kappa.max() > FIVE.limits.kappa_max  # the guess violates kappa
    assert result.status is Status.CONVERGED
    assert result.active["conditioning"] >= 1  # ALD's path rides the kappa_max contour
    rc = recheck(FIVE, ref.start, ref.goal, result.trajectory.h, result.trajectory.v)
    assert rc.max_violation <= 1e-6, rc.violations
    assert rc.conditioning_active
    assert rc.kappa_max_seen <= FIVE.limits.kappa_max * (1 + 1e-6)


# --- the independent re-check ------------------------------------------------------------------


def test_recheck_agrees_with_the_solver_and_catches_violations():
    cfg = Config()
    problems = [make_problem(cfg), make_problem(cfg, (0.3, -0.9), (-0.5, -1.5))]
    for p, r in zip(problems, solve_batch(problems), strict=True):
        rc = recheck(cfg, p.start, p.goal, r.trajectory.h, r.trajectory.v)
        assert rc.max_violation <= 1e-6
        for kind in ("force", "velocity", "workspace", "final_state", "period"):
            assert abs(rc.violations[kind] - r.violations[kind]) <= 1e-9, kind
        # an oscillation of ±0.6 m/s² on top: the forces break their limits
        wobble = 0.6 * (-1.0) ** np.arange(p.N)[:, None] * np.ones((1, 2))
        bad = recheck(cfg, p.start, p.goal, r.trajectory.h, r.trajectory.v + wobble)
        assert bad.violations["force"] > 0.01
        # periods stretched by 1.2: the path overshoots the goal and leaves the box;
        # the re-check scales the box rows as the solver does
        h, v = 1.2 * r.trajectory.h, r.trajectory.v
        off = recheck(cfg, p.start, p.goal, h, v)
        sc = score(
            Transcription.of(p),
            h[None],
            v[None],
            BatchData.from_arrays(np.asarray([p.start]), np.asarray([p.goal])),
        )
        assert off.violations["workspace"] > 0.01
        assert off.violations["workspace"] == pytest.approx(sc.violations["workspace"][0], rel=1e-9)


def test_samples_of_the_five_bar_carry_its_names(five_bar_reference):
    _, result = five_bar_reference
    table = samples_table(result, 3, "train", FIVE.machine)
    assert table.schema == samples_schema(FIVE.machine)
    q = np.column_stack([table.column("q1").to_numpy(), table.column("q2").to_numpy()])
    X = np.column_stack([table.column("x").to_numpy(), table.column("y").to_numpy()])
    np.testing.assert_allclose(q, FIVE.machine.inverse_kinematics(X))


def test_a_sample_in_the_other_assembly_mode_is_infinitely_infeasible():
    """The five-bar's conditioning row: 1 - kappa_max s (s the signed 1/kappa) in the chosen
    mode, +inf beyond the type-2 singularity, so that ALD refuses steps that hop across it."""
    import torch

    from pkmpipe.ocp.transcription import DTYPE, BatchData, evaluate

    tr = Transcription(FIVE, (), False)
    N = FIVE.problem.N
    starts = torch.tensor(
        [[-0.5, 0.6], [0.0, 0.6]], dtype=DTYPE
    )  # the second rolls into the pocket
    h = torch.full((2, N), 0.2, dtype=DTYPE)
    v = torch.zeros((2, N, 2), dtype=DTYPE)
    v[1, 0, 1] = -1.0  # from y = 0.6 down at 0.2 m/s, through the zone and the pocket
    data = BatchData(starts, torch.zeros_like(starts), starts, torch.zeros((2, 0, 2), dtype=DTYPE))
    ev = evaluate(tr, h, v, data)
    g = ev.g[:, tr.layout().ineq["conditioning"]][:, : N - 1]
    X = ev.X[:, 1:N].numpy()
    s = FIVE.machine.inverse_condition_number(X)
    assert (s[1] <= 0).any()  # some samples of the second move lie in the pocket
    np.testing.assert_allclose(g[0].numpy(), 1.0 - FIVE.limits.kappa_max * s[0])
    assert np.isinf(g[1].numpy()[s[1] <= 0]).all()
    assert np.isfinite(g[1].numpy()[s[1] > 0]).all()
