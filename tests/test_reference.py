"""The reference solvers of the SPEC §4 problem check each other (and will check ALD).

Three independent writings of the problem meet here: the CasADi/IPOPT planner
(``pkmpipe.reference.ipopt``), the numpy/SLSQP helper (``tests/reference_slsqp.py``) and a
plain-loop evaluator below, which builds the machine from first principles (mass matrix from the
bodies' kinetic energy, Coriolis terms by differentiating it, condition number by SVD, the kinetic
integral by Simpson's rule) rather than from SPEC's closed forms.

The problem has nearby local optima (SPEC §4: unique to about 1e-3 in cost, from the sharp
dry-friction smoothing). Where the two solvers land in different ones, each must recognize the
other's better point: warm-started there, it stays (to 1e-6).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")

import reference_slsqp as slsqp

from pkmpipe.config import Config, CostConfig, MachineConfig
from pkmpipe.exceptions import ConfigError
from pkmpipe.ocp.problem import (
    PAPER_GOAL,
    PAPER_PASSAGES,
    PAPER_START,
    arc_length_indices,
    make_problem,
)
from pkmpipe.reference import IpoptPlanner, random_pairs
from pkmpipe.reference import ipopt as ipopt_module

#: Relative cost agreement asked of the two solvers (when they find the same optimum).
AGREE = 1e-4
#: SPEC §4: the optimum is unique to about 1e-3 in cost.
UNIQUE = 1e-3
#: Scaled constraint violation allowed at a solution, as the plain-loop check measures it.
FEASIBLE = 1e-6


# --- third transcription: plain loops, machine from first principles --------------------------


def _ik(cfg: MachineConfig, x: float, y: float) -> tuple[float, float]:
    """Slider heights (sliders above the EE): ``(x ± (R - r))² + (y_i - y)² = L²``."""
    a1, a2 = x + cfg.r - cfg.R, x - cfg.r + cfg.R
    return y + math.sqrt(cfg.L**2 - a1**2), y + math.sqrt(cfg.L**2 - a2**2)


def _jac(cfg: MachineConfig, x: float) -> np.ndarray:
    """``q̇ = J Ẋ`` by differentiating the IK by hand: ``dy_i/dx = -a_i / s_i``, ``dy_i/dy = 1``."""
    rows = []
    for a in (x + cfg.r - cfg.R, x - cfg.r + cfg.R):
        rows.append([-a / math.sqrt(cfg.L**2 - a**2), 1.0])
    return np.array(rows)


def _kinetic(cfg: MachineConfig, x: float, Xd: np.ndarray) -> float:
    """Kinetic energy of the bodies (SPEC §2 table): EE point mass, rods ``A_i B_i``, sliders."""
    qd = _jac(cfg, x) @ Xd
    T = 0.5 * cfg.m_ee * float(Xd @ Xd)
    for i in range(2):
        vA, vB = Xd, np.array([0.0, qd[i]])
        T += cfg.m_leg / 6.0 * float(vA @ vA + vA @ vB + vB @ vB) + 0.5 * cfg.m_s * float(vB @ vB)
    return T


def _mass(cfg: MachineConfig, x: float) -> np.ndarray:
    """``M`` by polarization of the kinetic energy (never SPEC's closed form)."""
    e = np.eye(2)
    M = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            M[i, j] = (
                _kinetic(cfg, x, e[i] + e[j]) - _kinetic(cfg, x, e[i]) - _kinetic(cfg, x, e[j])
            )
    return M


def _potential(cfg: MachineConfig, x: float, y: float) -> float:
    y1, y2 = _ik(cfg, x, y)
    heights = cfg.m_ee * y + cfg.m_leg * (y + y1) / 2 + cfg.m_leg * (y + y2) / 2
    return -cfg.g_y * (heights + cfg.m_s * (y1 + y2))


def _tau(cfg: MachineConfig, X: np.ndarray, Xd: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Eq. (6) from Lagrange's equations, derivatives of ``M`` and ``V`` by central differences."""
    x, y = float(X[0]), float(X[1])
    d = 1e-6
    dM = (_mass(cfg, x + d) - _mass(cfg, x - d)) / (2 * d)  # M depends on x only
    c = Xd[0] * dM @ Xd - 0.5 * np.array([Xd @ dM @ Xd, 0.0])
    G = np.array(
        [
            (_potential(cfg, x + d, y) - _potential(cfg, x - d, y)) / (2 * d),
            (_potential(cfg, x, y + d) - _potential(cfg, x, y - d)) / (2 * d),
        ]
    )
    smooth = [2 / math.pi * math.atan(float(u) / cfg.eps_f) for u in Xd]
    fc = np.array([cfg.C_v[i] * Xd[i] + cfg.C_d[i] * smooth[i] for i in range(2)])
    F = _mass(cfg, x) @ A + c + G + fc
    J = _jac(cfg, x)
    qd = J @ Xd
    fr = np.array([cfg.F_v * u + cfg.F_c * 2 / math.pi * math.atan(u / cfg.eps_f) for u in qd])
    return np.linalg.solve(J.T, F) + fr


def loop_check(
    config: Config,
    start: Sequence[float],
    goal: Sequence[float],
    h: np.ndarray,
    v: np.ndarray,
    passages: Sequence[Sequence[float]] = (),
    indices: Sequence[int] = (),
    energy_only: bool = False,
) -> tuple[float, dict[str, float]]:
    """Cost (17) and the worst scaled violation of each SPEC §4 constraint, sample by sample."""
    m, lim, ws, w = config.machine, config.limits, config.workspace, config.cost
    N = config.problem.N
    X = [np.asarray(start, dtype=float)]
    Xd = [np.zeros(2)]
    cost = 0.0
    worst = dict.fromkeys(
        (
            "period",
            "acceleration",
            "final",
            "force",
            "workspace",
            "velocity",
            "kappa",
            "time",
            "passage",
        ),
        0.0,
    )

    def bad(kind: str, value: float) -> None:
        worst[kind] = max(worst[kind], value)

    w_t = 0.0 if energy_only else w.w_t
    for k in range(N):
        hk, vk = float(h[k]), np.asarray(v[k], dtype=float)
        if not energy_only:
            bad("period", max(lim.h_min - hk, 0.0) / lim.h_min)
            bad("period", max(hk - lim.h_max, 0.0) / lim.h_max)
        for i in range(2):
            bad("acceleration", max(abs(vk[i]) - lim.a_max, 0.0) / lim.a_max)
        X.append(X[k] + hk * Xd[k] + 0.5 * hk**2 * vk)
        Xd.append(Xd[k] + hk * vk)
        t_start, t_end = _tau(m, X[k], Xd[k], vk), _tau(m, X[k + 1], Xd[k + 1], vk)
        for tau in (t_start, t_end):
            for i in range(2):
                bad("force", max(tau[i] - lim.tau_max[i], 0.0) / abs(lim.tau_max[i]))
                bad("force", max(lim.tau_min[i] - tau[i], 0.0) / abs(lim.tau_min[i]))

        def e(tau: np.ndarray) -> float:
            return sum((tau[i] / lim.tau_max[i]) ** 2 for i in range(2))

        def speed2(t: float, k: int = k, vk: np.ndarray = vk) -> float:
            u = Xd[k] + t * vk
            return float(u @ u) / lim.v_max**2

        if w.quadrature == "left":
            cost += hk * (w.w_e * e(t_start) + w.w_v * speed2(0.0) + w_t)
        else:
            simpson = hk / 6 * (speed2(0.0) + 4 * speed2(hk / 2) + speed2(hk))  # exact: quadratic
            cost += w.w_e * hk / 2 * (e(t_start) + e(t_end)) + w.w_v * simpson + w_t * hk
    for k in range(N + 1):
        x, y = X[k]
        width = (ws.x_max - ws.x_min, ws.y_max - ws.y_min)
        bad("workspace", max(ws.x_min - x, x - ws.x_max, 0.0) / width[0])
        bad("workspace", max(ws.y_min - y, y - ws.y_max, 0.0) / width[1])
        for i in range(2):
            bad("velocity", max(abs(Xd[k][i]) - lim.v_max, 0.0) / lim.v_max)
        kappa = float(np.linalg.cond(_jac(m, x)))
        bad("kappa", max(kappa - lim.kappa_max, 0.0) / lim.kappa_max)
        bad("kappa", max(lim.kappa_min - kappa, 0.0) / max(lim.kappa_min, 1.0))
    for i in range(2):
        bad("final", abs(X[N][i] - goal[i]))
        bad("final", abs(Xd[N][i]) / lim.v_max)
    if not energy_only:
        bad("time", max(float(np.sum(h)) - lim.T_max, 0.0) / lim.T_max)
    for p, k in zip(passages, indices, strict=True):
        dist = math.hypot(X[k][0] - p[0], X[k][1] - p[1])
        bad("passage", max(dist - lim.tol_pass, 0.0) / lim.tol_pass)
    return cost, worst


# --- fixtures and cases -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def cfg() -> Config:
    return Config()


@pytest.fixture(scope="module")
def planners(cfg: Config) -> dict[tuple[int, bool, bool], IpoptPlanner]:
    """IPOPT planners by (passages, energy_only, warm_start), built on first use."""

    class Lazy(dict[tuple[int, bool, bool], IpoptPlanner]):
        def __missing__(self, key: tuple[int, bool, bool]) -> IpoptPlanner:
            n, eo, warm = key
            self[key] = IpoptPlanner(cfg, n_passages=n, energy_only=eo, warm_start=warm)
            return self[key]

    return Lazy()


_PAIRS = random_pairs(Config().workspace, 10, Config().dataset.seed)
_IDX = arc_length_indices(PAPER_START, PAPER_PASSAGES, PAPER_GOAL, Config().problem.N)

#: name, start, goal, passages, passage indices, energy_only
CASES = [
    ("paper", PAPER_START, PAPER_GOAL, (), (), False),
    ("passages", PAPER_START, PAPER_GOAL, PAPER_PASSAGES, _IDX, False),
    ("energy_only", PAPER_START, PAPER_GOAL, (), (), True),
    ("random0", tuple(_PAIRS[0, :2]), tuple(_PAIRS[0, 2:]), (), (), False),
    ("random1", tuple(_PAIRS[1, :2]), tuple(_PAIRS[1, 2:]), (), (), False),
]
#: about 4 s each: IPOPT needs ~450 iterations on the passage case; on random0 the solvers find
#: distinct local optima (SLSQP's is 1.6e-4 better) and IPOPT is warm-started at SLSQP's
_SLOW_CASES = {"passages", "random0"}


def _compare(cfg: Config, planners: dict, case: tuple) -> dict[str, float]:
    """Solve one case with both references, check them, and resolve distinct local optima."""
    _, start, goal, pts, idx, eo = case
    ri = planners[len(pts), eo, False].solve(start, goal, pts, idx)
    rs = slsqp.solve_slsqp(cfg, start, goal, pts, idx, energy_only=eo)
    assert ri.success, ri.status
    for name, res in (("ipopt", ri), ("slsqp", rs)):
        cost, worst = loop_check(cfg, start, goal, res.h, res.v, pts, idx, eo)
        assert cost == pytest.approx(res.cost, rel=1e-9), name
        assert max(worst.values()) <= FEASIBLE, (name, worst)
    gap = (rs.cost - ri.cost) / ri.cost
    assert abs(gap) <= UNIQUE
    if abs(gap) > AGREE:
        # distinct local optima: the solver that found the worse one keeps the better one
        if gap < 0:
            again = planners[len(pts), eo, True].solve(start, goal, pts, idx, x0=(rs.h, rs.v))
            assert again.cost <= rs.cost * (1 + 1e-6)
        else:
            kept = slsqp.solve_slsqp(cfg, start, goal, pts, idx, eo, x0=(ri.h, ri.v))
            assert kept.cost <= ri.cost * (1 + 1e-6)
    return {"gap": gap, "ipopt": ri.cost, "slsqp": rs.cost, "tf": ri.travel_time}


# --- the machine and the transcriptions -------------------------------------------------------


def test_forces_agree_with_machine_model_and_first_principles(cfg: Config) -> None:
    """Reference forces = pkmpipe's inverse dynamics = Lagrange from the bodies' kinetic energy."""
    from pkmpipe.machine import inverse_dynamics

    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-0.8, 0.8, 25), rng.uniform(-1.72, -0.72, 25)])
    Xd = rng.uniform(-0.2, 0.2, (25, 2))
    A = rng.uniform(-0.5, 0.5, (25, 2))
    for machine in (cfg.machine, dataclasses.replace(cfg.machine, g_y=-9.81, C_v=(30.0, 10.0))):
        ours = slsqp.forces(Config(machine=machine), X, Xd, A)
        theirs = inverse_dynamics(X, Xd, A, machine)
        loops = np.array([_tau(machine, X[i], Xd[i], A[i]) for i in range(25)])
        np.testing.assert_allclose(ours, theirs, rtol=1e-10, atol=1e-8)
        np.testing.assert_allclose(loops, theirs, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("quadrature", ["interval", "left"])
@pytest.mark.parametrize("energy_only", [False, True])
def test_three_transcriptions_agree_on_a_given_trajectory(
    cfg: Config, quadrature: str, energy_only: bool
) -> None:
    config = cfg.replace(cost=CostConfig(quadrature=quadrature, w_e=1.3, w_v=0.7, w_t=1.1))
    N = config.problem.N
    rng = np.random.default_rng(11)
    h = np.full(N, config.limits.T_max / N) if energy_only else rng.uniform(0.1, 0.6, N)
    v = rng.normal(0.0, 0.05, (N, 2))
    start, goal = (-0.3, -1.2), (0.2, -1.1)
    pts = ((0.0, -1.15),)
    planner = IpoptPlanner(config, n_passages=1, energy_only=energy_only)
    ev = planner.evaluate(h, v, start, goal, pts, (8,))
    tr = slsqp._Transcription(
        config, np.array(start), np.array(goal), np.array(pts), (8,), energy_only, "acceleration"
    )
    terms = tr.terms(tr.pack(h, v)[None])[0][0]
    cost, _ = loop_check(config, start, goal, h, v, pts, (8,), energy_only)
    assert [ev.cost_energy, ev.cost_kinetic, ev.cost_time] == pytest.approx(terms, rel=1e-12)
    assert ev.cost == pytest.approx(cost, rel=1e-9)
    if energy_only:
        assert ev.cost_time == 0.0
    # the velocity form of the SLSQP helper is the same rollout (it imposes rest at k = N)
    tv = slsqp._Transcription(
        config, np.array(start), np.array(goal), np.array(pts), (8,), energy_only, "velocity"
    )
    _, v2, X2, _ = tv.split(tv.pack(h, v)[None])
    np.testing.assert_allclose(v2[0, :-1], v[:-1], atol=1e-12)
    np.testing.assert_allclose(X2[0, :-1], ev.X[:-1], atol=1e-12)


# --- the two solvers agree --------------------------------------------------------------------


@pytest.mark.parametrize(
    "case",
    [pytest.param(c, marks=[pytest.mark.slow] if c[0] in _SLOW_CASES else []) for c in CASES],
    ids=[c[0] for c in CASES],
)
def test_ipopt_and_slsqp_agree(cfg: Config, planners: dict, case: tuple) -> None:
    out = _compare(cfg, planners, case)
    print(f"{case[0]}: IPOPT {out['ipopt']:.8f}, SLSQP {out['slsqp']:.8f}, gap {out['gap']:+.1e}")


@pytest.mark.slow
def test_ipopt_and_slsqp_agree_on_ten_random_moves(cfg: Config, planners: dict) -> None:
    gaps = []
    for i, p in enumerate(_PAIRS):
        case = (f"random{i}", tuple(p[:2]), tuple(p[2:]), (), (), False)
        gaps.append(_compare(cfg, planners, case)["gap"])
    gaps_arr = np.abs(gaps)
    print(
        f"|gap| median {np.median(gaps_arr):.1e}, max {gaps_arr.max():.1e}, "
        f"within {AGREE:g}: {np.sum(gaps_arr <= AGREE)}/10"
    )
    assert np.sum(gaps_arr <= AGREE) >= 8


def test_left_quadrature_solution_is_feasible(cfg: Config) -> None:
    config = cfg.replace(cost=CostConfig(quadrature="left"))
    res = IpoptPlanner(config).solve(PAPER_START, PAPER_GOAL)
    assert res.success, res.status
    cost, worst = loop_check(config, PAPER_START, PAPER_GOAL, res.h, res.v)
    assert cost == pytest.approx(res.cost, rel=1e-9)
    assert max(worst.values()) <= FEASIBLE


# --- SPEC claims ------------------------------------------------------------------------------


def test_time_energy_is_faster_than_energy_only(cfg: Config, planners: dict) -> None:
    """SPEC §8 (independent IPOPT on this spec): time-energy 16.8% faster than energy-only."""
    te = planners[0, False, False].solve(PAPER_START, PAPER_GOAL)
    eo = planners[0, True, False].solve(PAPER_START, PAPER_GOAL)
    assert te.success
    assert eo.success
    assert eo.travel_time == pytest.approx(cfg.limits.T_max)
    assert te.travel_time < eo.travel_time
    faster = 1.0 - te.travel_time / eo.travel_time
    print(
        f"paper case: tf {te.travel_time:.4f} s (cost {te.cost:.6f}) vs energy-only "
        f"{eo.travel_time:.1f} s (cost {eo.cost:.6f}): {100 * faster:.2f}% faster"
    )
    assert faster == pytest.approx(0.168, abs=0.002)  # measured 16.76%


@pytest.mark.slow
def test_h_max_binds_about_half_of_random_moves(cfg: Config, planners: dict) -> None:
    """SPEC §4: h_max binds most often (about half of random moves); a_max never binds."""
    pairs = random_pairs(cfg.workspace, 30, cfg.dataset.seed)
    planner = planners[0, False, False]
    results = [planner.solve(p[:2], p[2:]) for p in pairs]
    assert all(r.success for r in results)
    share = {
        kind: np.mean([r.active[kind] > 0 for r in results])
        for kind in ("h_max", "velocity", "force", "acceleration", "workspace", "conditioning")
    }
    print("share of random moves with the constraint active:", share)
    assert 0.3 <= share["h_max"] <= 0.7  # measured 0.50 here, 0.475 on 200 other pairs
    assert share["h_max"] == max(share.values())
    assert share["acceleration"] == 0.0


# --- planner API and failure paths ------------------------------------------------------------


def test_ipopt_result_and_problem_interface(cfg: Config, planners: dict) -> None:
    problem = make_problem(cfg, PAPER_START, PAPER_GOAL, PAPER_PASSAGES[:1])
    res = planners[1, False, False].solve_problem(problem)
    N = cfg.problem.N
    assert res.h.shape == (N,)
    assert res.v.shape == (N, 2)
    assert res.X.shape == (N + 1, 2)
    assert res.tau_start.shape == res.tau_end.shape == (N, 2)
    assert res.cost == pytest.approx(res.cost_energy + res.cost_kinetic + res.cost_time)
    assert res.success, res.status
    assert res.evaluation.passage_errors[0] <= cfg.limits.tol_pass * (1 + 1e-8)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.success = False


def test_refuses_inputs_it_cannot_handle(cfg: Config, planners: dict) -> None:
    planner = planners[0, False, False]
    with pytest.raises(ConfigError, match="1 passages given to a planner built for n_passages = 0"):
        planner.solve(PAPER_START, PAPER_GOAL, [(0.0, -1.4)])
    with pytest.raises(ConfigError, match="n_passages = 20 is not allowed"):
        IpoptPlanner(cfg, n_passages=20)
    with pytest.raises(ConfigError, match="strictly increasing"):
        planners[3, False, False].solve(PAPER_START, PAPER_GOAL, PAPER_PASSAGES, (5, 5, 9))
    contact = dataclasses.replace(cfg.machine, C_v=(10.0, 0.0), C_dec=(0.1, 0.0))
    with pytest.raises(ConfigError, match="C_dec"):
        IpoptPlanner(cfg.replace(machine=contact))
    with pytest.raises(ConfigError, match="planner was built for 0 passages"):
        planner.solve_problem(make_problem(cfg, PAPER_START, PAPER_GOAL, PAPER_PASSAGES))


def test_missing_casadi_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "casadi", None)
    with pytest.raises(ImportError, match="needs casadi"):
        ipopt_module._casadi()


def test_random_pairs_follow_the_spec_rule(cfg: Config) -> None:
    from pkmpipe.dataset.pairs import draw_pairs

    pairs = random_pairs(cfg.workspace, 40, cfg.dataset.seed)
    np.testing.assert_array_equal(pairs, draw_pairs(40, cfg.dataset.seed, cfg.workspace))
    assert np.all(np.hypot(pairs[:, 2] - pairs[:, 0], pairs[:, 3] - pairs[:, 1]) >= 0.2)
    ws = cfg.workspace
    assert np.all((pairs[:, ::2] >= ws.x_min) & (pairs[:, ::2] <= ws.x_max))
    assert np.all((pairs[:, 1::2] >= ws.y_min) & (pairs[:, 1::2] <= ws.y_max))


# --- the benchmark runs -----------------------------------------------------------------------


def _run_bench(tmp_path: Path, *options: str) -> dict:
    out = tmp_path / "planner.json"
    root = Path(__file__).resolve().parents[1]
    subprocess.run(
        [sys.executable, "-m", "bench.planner", "--n", "2", "--out", str(out), *options],
        cwd=root,
        check=True,
        capture_output=True,
        env={**os.environ, "COLUMNS": "160"},
    )
    return json.loads(out.read_text())


def test_benchmark_runs_the_ipopt_half(tmp_path: Path) -> None:
    data = _run_bench(tmp_path, "--no-ald")
    assert data["n"] == 2
    assert data["ald"] is None
    assert data["summary"]["IPOPT"]["success_rate"] == 1.0
    assert len(data["ipopt"]["records"]) == 2


@pytest.mark.slow
def test_benchmark_runs_ald_per_trajectory_and_batched(tmp_path: Path) -> None:
    data = _run_bench(tmp_path)
    assert set(data["summary"]) == {"IPOPT", "ALD solve", "ALD solve_batch (2)"}
    for row in data["summary"].values():
        assert row["max_violation"] < 1e-6
    assert abs(data["summary"]["ALD solve"]["gap"]["max"]) < UNIQUE
