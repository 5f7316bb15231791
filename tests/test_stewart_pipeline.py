"""The Gough–Stewart platform in the pipeline (issue 13): its configuration file, poses of six
numbers at the CLI, bad input as one-line errors naming the field, and the independent re-check
of a whole data set."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from cli_checks import one_line_error
from typer.testing import CliRunner

from cli.common import join_poses
from cli.main import app
from pkmpipe.config import load_config
from pkmpipe.evaluation.recheck import recheck, recheck_dataset
from pkmpipe.machine.stewart import Stewart
from pkmpipe.machine.workspace import straight_paths

ROOT = Path(__file__).resolve().parent.parent
STEWART_TOML = str(ROOT / "configs" / "stewart.toml")


@pytest.fixture(scope="module")
def runner() -> CliRunner:
    return CliRunner()


def test_the_config_file_brings_the_kind_defaults_and_the_learning_inputs():
    cfg = load_config(STEWART_TOML)
    assert isinstance(cfg.machine, Stewart)
    assert cfg.machine.n_dof == 6
    # 12 state inputs plus the goal's 6 (the data set's columns), outputs 6 forces and h
    assert cfg.train.inputs == "state+goal"
    # the robustness sweep varies the platform (payload_key m_p) about the model's mass
    masses = cfg.evaluate.robustness_m_ee
    assert cfg.machine.payload_key == "m_p"
    assert min(masses) < cfg.machine.m_p < max(masses)
    assert any(abs(m - cfg.machine.m_p) <= 0.5 for m in masses)


def test_straight_paths_interpolate_six_coordinates():
    # the report's conditioning section draws the reference move's straight line in the
    # machine's own coordinates (it assumed planar pairs once, and pkm evaluate failed)
    a = np.array([0.1, -0.2, 1.0, 0.05, -0.1, 0.17])
    b = np.array([-0.1, 0.2, 1.1, -0.05, 0.1, -0.17])
    line = straight_paths(np.concatenate([a, b])[None], n=5)[0]
    assert line.shape == (5, 6)
    for i, t in enumerate(np.linspace(0.0, 1.0, 5)):
        np.testing.assert_allclose(line[i], (1 - t) * a + t * b, rtol=0, atol=1e-15)


def test_join_poses_reads_six_numbers_and_leaves_the_rest():
    args = [
        "--start",
        "0.1",
        "0",
        "2",
        "0",
        "-0.05",
        "0.1",
        "--goal",
        "0",
        "0",
        "2",
        "0",
        "0",
        "0",
        "--json",
    ]
    assert join_poses(args) == ["--start", "0.1 0 2 0 -0.05 0.1", "--goal", "0 0 2 0 0 0", "--json"]
    assert join_poses(["--start=0", "-1", "--json"]) == ["--start=0 -1", "--json"]
    assert join_poses(["--set", "problem.N=4", "--start", "1"]) == [
        "--set",
        "problem.N=4",
        "--start",
        "1",
    ]


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        # a pose outside the box (psi beyond its 0.2 rad)
        (
            ["--start", "0", "0", "2", "0", "0", "0.5", "--goal", "0", "0", "2", "0", "0", "0"],
            ["start = (0.0, 0.0, 2.0, 0.0, 0.0, 0.5)", "outside the workspace", "psi in"],
        ),
        (
            ["--goal", "0", "0", "1.5", "0", "0", "0", "--start", "0", "0", "2", "0", "0", "0"],
            ["goal = (0.0, 0.0, 1.5, 0.0, 0.0, 0.0)", "outside the workspace"],
        ),
        # five numbers for a six-axis machine
        (
            ["--start", "0", "0", "2", "0", "0", "--goal", "0", "0", "2", "0", "0", "0"],
            ["--start '0 0 2 0 0'", "expected 6 numbers"],
        ),
        # a box that reaches beyond the tilt limit, or legs beyond their stroke
        (
            ["--set", "workspace.phi_max=0.4", "--set", "workspace.theta_max=0.4"],
            ["workspace", "phi in [-0.12, 0.4]", "tilt limit machine.tilt_max"],
        ),
        (["--set", "machine.l_max=3.0"], ["machine.l_max = 3.0", "not reachable"]),
        (["--set", "machine.tilt_max=2.0"], ["machine.tilt_max = 2.0"]),
    ],
)
def test_bad_stewart_input_is_a_one_line_error_naming_the_field(runner, args, fragments):
    one_line_error(runner.invoke(app, ["plan", "--config", STEWART_TOML, *args]), *fragments)


def test_execute_reads_poses_of_the_machines_dimension(runner, tmp_path):
    # the pose is parsed before the model is read: a wrong count is named first
    result = runner.invoke(
        app,
        [
            "execute",
            "--model",
            str(tmp_path),
            "--config",
            STEWART_TOML,
            "--start",
            "0",
            "0",
            "2",
            "--goal",
            "0",
            "0",
            "2",
            "0",
            "0",
            "0",
        ],
    )
    assert result.exit_code == 1
    assert "Traceback" not in result.output


def test_recheck_dataset_agrees_with_the_solver_and_catches_a_tampered_sample(runner, tmp_path):
    run = tmp_path / "run"
    result = runner.invoke(
        app,
        [
            "generate",
            "--run-dir",
            str(run),
            "--n-trajectories",
            "4",
            "--jobs",
            "1",
            "--set",
            "problem.N=10",
        ],
    )
    assert result.exit_code == 0, result.output
    chk = recheck_dataset(run)
    trajs = pq.read_table(run / "dataset" / "trajectories.parquet").to_pydict()
    assert chk.n == 4
    assert chk.converged == sum(s == "converged" for s in trajs["status"]) >= 3
    assert chk.passed == chk.converged
    assert chk.worst <= 1e-6
    # the solver's own figure and the independent one agree where both are tiny
    for tid, mv in zip(trajs["traj_id"], trajs["max_violation"], strict=True):
        if tid in chk.violations:
            assert chk.violations[tid] <= max(10 * mv, 1e-8)
    # one acceleration changed: the final state is missed, the re-check sees it
    samples = pq.read_table(run / "dataset" / "samples.parquet")
    cols = samples.to_pydict()
    tid = next(iter(chk.violations))
    row = next(
        i
        for i, (t, k) in enumerate(zip(cols["traj_id"], cols["k"], strict=True))
        if t == tid and k == 3
    )
    cols["ax"][row] += 0.5
    pq.write_table(
        type(samples).from_pydict(cols, schema=samples.schema), run / "dataset" / "samples.parquet"
    )
    bad = recheck_dataset(run)
    assert bad.violations[tid] > 1e-3
    assert bad.passed == chk.passed - 1


def test_recheck_of_a_stewart_pose_sequence_sees_forces_and_workspace():
    # an independent figure on the six-axis machine: a move that holds still at the home pose
    # needs the static forces only (inside the limits), one far outside the box is refused
    cfg = load_config(STEWART_TOML)
    home = cfg.machine.home
    N = 4
    rest = recheck(cfg, home, home, np.full(N, 0.5), np.zeros((N, 6)))
    assert rest.max_violation == 0.0
    v = np.zeros((N, 6))
    v[0, 2], v[1, 2] = 40.0, -40.0  # 40 m/s² up then down: beyond the force limits
    jump = recheck(cfg, home, home + np.array([0, 0, 0.5 * 40 * 0.25, 0, 0, 0]), np.full(N, 0.5), v)
    assert jump.violations["force"] > 0.1
    assert jump.violations["acceleration"] > 1.0


def test_the_report_draws_the_platform_its_leg_forces_and_periods():
    from types import SimpleNamespace

    from pkmpipe.evaluation.recheck import rollout
    from pkmpipe.evaluation.report import _spatial_figures

    cfg = load_config(STEWART_TOML)
    m = cfg.machine
    N = 6
    h = np.full(N, 0.3)
    v = np.zeros((N, 6))
    v[:3, 0], v[3:, 0] = 0.5, -0.5  # a rest-to-rest move along x
    X, Xd = rollout(m.home, np.zeros(6), h, v)
    traj = SimpleNamespace(
        h=h,
        X=X,
        tau_start=m.decoupling_force(X[:-1], Xd[:-1], v),
        tau_end=m.decoupling_force(X[1:], Xd[1:], v),
    )
    figs = _spatial_figures(SimpleNamespace(trajectory=traj), cfg, "reference move")
    assert set(figs) == {"fig06_path_3d.png", "fig06_forces.png", "fig06_periods.png"}
    forces = figs["fig06_forces.png"][0]
    assert sum(ax.get_visible() for ax in forces.axes) == m.n_act  # one panel per leg
    # the 2-DOF report keeps its planar panels only
    assert _spatial_figures(SimpleNamespace(trajectory=traj), load_config(), "paper case") == {}


def test_the_reference_move_turns_the_platform_within_its_limits():
    """The default move changes the orientation on every angle (issue 13: paper-like case),
    both ends inside the box, below the tilt limit, reachable and well conditioned."""
    from pkmpipe.ocp.cases import CHORD_END_KAPPA, reference_cases

    cfg = load_config(STEWART_TOML)
    ref = reference_cases(cfg)
    a, b = np.array(ref.start), np.array(ref.goal)
    assert np.all(np.abs(b[3:] - a[3:]) > 0.05)  # rad: a real turn on phi, theta and psi
    assert np.linalg.norm(b[:2] - a[:2]) > 0.3  # m: and a real move
    ends = np.stack([a, b])
    line = a + np.linspace(0.0, 1.0, 50)[:, None] * (b - a)
    assert cfg.workspace.contains(a)
    assert cfg.workspace.contains(b)
    assert np.all(cfg.machine.tilt(line) < cfg.machine.tilt_max)
    assert np.all(np.asarray(cfg.machine.reach_margin(line)) > 0.0)
    kappa = np.asarray(cfg.machine.condition_number(ends))
    assert np.all(kappa <= CHORD_END_KAPPA * cfg.limits.kappa_max)


def _stewart_moves(cfg, n):
    from pkmpipe.dataset.pairs import admissible_ends, draw_pairs
    from pkmpipe.ocp.problem import make_problem

    ds = cfg.dataset
    pairs = draw_pairs(n, ds.seed, cfg.workspace, ds.min_distance, admissible_ends(cfg))
    return [make_problem(cfg)] + [make_problem(cfg, p[:6], p[6:]) for p in pairs]


@pytest.mark.parametrize("N", [10, 20])
def test_the_cruise_guess_is_feasible_reaches_the_goal_and_cruises_at_the_speed_limit(N):
    # the kind's cold start: checked by the independent re-check (its own rollout and forces)
    from pkmpipe.ocp.initial import SPEED_MARGIN, initial_guess

    cfg = load_config(STEWART_TOML, [f"problem.N={N}"])
    assert cfg.solver.initial == "cruise"
    vmax = np.asarray(cfg.limits.velocity_limits(cfg.machine))
    for p in _stewart_moves(cfg, 5):
        h, v = initial_guess(p)
        chk = recheck(cfg, p.start, p.goal, h, v)
        assert chk.max_violation <= 1e-12, chk.violations  # final state at rest included
        # unequal periods: short ramps, long cruise, and the cruise at the margin of the limit
        assert h.max() > 3.0 * h.min()
        from pkmpipe.evaluation.recheck import rollout as exact_rollout

        _, Xd = exact_rollout(np.asarray(p.start), np.zeros(6), h, v)
        cruise = np.abs(Xd[N // 2]) / vmax
        np.testing.assert_allclose(cruise.max(), SPEED_MARGIN, rtol=1e-12)


def test_the_equal_guess_is_kept_for_the_paper_machine_and_on_request():
    from pkmpipe.ocp.initial import initial_guess
    from pkmpipe.ocp.problem import make_problem

    for cfg in (load_config(None), load_config(STEWART_TOML, ["solver.initial=equal"])):
        h, _ = initial_guess(make_problem(cfg))
        assert np.all(h == h[0])


def test_the_stewart_moves_converge_in_few_newton_iterations():
    # issue 13, N = 10: from the equal periods and the smooth Newton model the reference move
    # took 87 inner iterations and the third random move of the data set's seed stopped at
    # max_outer after 4700; the bound leaves room for other paths, not for the old behaviour
    from pkmpipe.ald import solve_batch

    cfg = load_config(STEWART_TOML, ["problem.N=10"])
    moves = _stewart_moves(cfg, 3)
    problems = [moves[0], moves[3]]
    for p, res in zip(problems, solve_batch(problems), strict=True):
        assert res.status.value == "converged"
        assert res.n_inner <= 120
        chk = recheck(cfg, p.start, p.goal, res.trajectory.h, res.trajectory.v)
        assert chk.max_violation <= 1e-6


def test_a_pairs_file_of_one_stewart_move_shows_its_six_coordinates(runner, tmp_path):
    # the move table names every task coordinate and the machine's units (m and rad)
    start = [0.05, -0.10, 1.95, 0.05, 0.02, -0.10]
    goal = [-0.15, 0.10, 2.00, -0.05, 0.05, 0.10]
    names = ("x", "y", "z", "phi", "theta", "psi")
    header = [f"{c}0" for c in names] + [f"{c}T" for c in names]
    f = tmp_path / "pairs.csv"
    f.write_text(",".join(header) + "\n" + ",".join(str(v) for v in start + goal) + "\n")
    res = runner.invoke(
        app,
        ["plan", "--config", STEWART_TOML, "--set", "problem.N=6", "--pairs", str(f)],
    )
    assert res.exit_code == 0, res.output
    # the row as one text, whatever the console's width wrapped
    row = res.output[res.output.index(" move ") : res.output.index(" stage ")]
    move = " ".join(row.replace("│", " ").split())
    for v in start + goal:
        assert f"{v:.4f}" in move
    assert "m, rad, rest to rest" in move
    assert "final position error (m, rad)" in " ".join(res.output.split())
    assert "final speed (m/s, rad/s)" in " ".join(res.output.split())
