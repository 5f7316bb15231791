"""The multi-stage online planner (SPEC §10) on a small data set of ALD moves.

Checks: every learned plan that says ``feasible`` is, by an independent computation (a
step-by-step rollout and the machine's inverse dynamics against the limits), and reaches its
goal at rest; no learned plan beats the optimum; refinement returns ALD's converged optimum
from the learned start; a saved planner plans the same after loading; bad input and a model of
another problem are one-line errors naming the field.
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from pkmpipe.ald import solve_batch
from pkmpipe.config import Config
from pkmpipe.exceptions import ArtifactError, ConfigError, ConvergenceWarning, DataError
from pkmpipe.machine import condition_number, inverse_dynamics
from pkmpipe.ocp.problem import make_problem
from pkmpipe.online.planner import MultiStagePlanner, PlanStatus
from pkmpipe.online.proposal import KINDS

#: Fresh moves: SPEC §6's rule with a seed of their own (none of them in the data set).
FRESH_SEED = 909


@pytest.fixture(scope="module")
def fresh(online_config):
    from pkmpipe.dataset.pairs import draw_pairs

    pairs = draw_pairs(12, FRESH_SEED, online_config.workspace)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        opt = solve_batch([make_problem(online_config, p[:2], p[2:]) for p in pairs])
    return pairs, opt


def _check_plan(cfg: Config, start, goal, h, v, tol=1e-6):
    """Independent verification: rollout, forces at both ends, every limit of SPEC §4."""
    lim, ws, m = cfg.limits, cfg.workspace, cfg.machine
    N = h.size
    X = np.zeros((N + 1, 2))
    Xd = np.zeros((N + 1, 2))
    X[0] = start
    for k in range(N):
        X[k + 1] = X[k] + h[k] * Xd[k] + 0.5 * h[k] ** 2 * v[k]
        Xd[k + 1] = Xd[k] + h[k] * v[k]
    tau = np.concatenate(
        [inverse_dynamics(X[:-1], Xd[:-1], v, m), inverse_dynamics(X[1:], Xd[1:], v, m)]
    )
    assert np.all(tau <= np.array(lim.tau_max) * (1 + tol))
    assert np.all(tau >= np.array(lim.tau_min) * (1 + tol))
    assert np.abs(Xd).max() <= lim.v_max * (1 + tol)
    assert np.abs(v).max() <= lim.a_max * (1 + tol)
    assert lim.h_min * (1 - tol) <= h.min()
    assert h.max() <= lim.h_max * (1 + tol)
    assert h.sum() <= lim.T_max * (1 + tol)
    assert np.all(X[:, 0] >= ws.x_min - tol)
    assert np.all(X[:, 0] <= ws.x_max + tol)
    assert np.all(X[:, 1] >= ws.y_min - tol)
    assert np.all(X[:, 1] <= ws.y_max + tol)
    assert condition_number(X[:, 0], m).max() <= lim.kappa_max
    assert np.abs(X[-1] - goal).max() <= 1e-9
    assert np.abs(Xd[-1]).max() <= 1e-9


def test_learned_plans_are_feasible_and_near_optimal(online_planner, online_config, fresh):
    pairs, opt = fresh
    for name in online_planner.models:
        lb = online_planner.learned(pairs[:, :2], pairs[:, 2:], models=(name,))
        assert lb.feasible.mean() >= 0.9, name
        for i in np.flatnonzero(lb.feasible):
            _check_plan(online_config, pairs[i, :2], pairs[i, 2:], lb.h[i], lb.v[i])
            if opt[i].success:
                ratio = lb.scores.cost[i] / opt[i].cost
                assert 1 - 1e-3 <= ratio <= 1.2, (name, i, ratio)


def test_plan_refines_where_asked_and_reaches_the_optimum(online_planner, fresh):
    pairs, opt = fresh
    plans = online_planner.plan(pairs[:6, :2], pairs[:6, 2:], refine="always")
    for p, o in zip(plans, opt[:6], strict=True):
        assert p.stage == "refined"
        assert p.status is PlanStatus.CONVERGED
        assert p.ald is not None
        np.testing.assert_allclose(p.ald.initial.h, p.learned_trajectory.h, atol=1e-12)
        assert p.cost <= p.learned_cost * (1 + 1e-9)
        assert abs(p.cost - o.cost) <= 1e-3 * o.cost  # SPEC §4: unique to about 1e-3
        assert p.worst_violation <= 1e-6
        assert p.final_position_error <= 1e-9


def test_unverified_moves_are_refined_or_say_so(online_planner, fresh):
    pairs, _ = fresh
    # a margin of zero leaves active constraints on the edge: some proposals fail verification
    tight = online_planner.config.replace(
        online=dataclasses.replace(
            online_planner.config.online, speed_margin=0.0, force_margin=0.0, repair_rounds=1
        )
    )
    planner = MultiStagePlanner(tight, online_planner.proposals, default_models=("knn",))
    learned = planner.plan(pairs[:, :2], pairs[:, 2:], refine=False)
    refined = planner.plan(pairs[:, :2], pairs[:, 2:], refine=True)
    for a, b in zip(learned, refined, strict=True):
        assert a.stage == "learned"
        assert a.status in (PlanStatus.FEASIBLE, PlanStatus.INFEASIBLE)
        assert (a.status is PlanStatus.FEASIBLE) == (a.worst_violation <= 1e-6)
        if a.status is PlanStatus.FEASIBLE:
            assert b.stage == "learned"
        else:
            assert b.stage == "refined"
            assert b.status in (PlanStatus.CONVERGED, PlanStatus.MAX_ITER, PlanStatus.INFEASIBLE)
        assert b.success or b.status is not PlanStatus.FEASIBLE
    assert any(a.status is PlanStatus.INFEASIBLE for a in learned)  # the refinement ran


def test_the_saved_planner_plans_the_same(online_planner, online_model_dir, fresh):
    pairs, _ = fresh
    loaded = MultiStagePlanner.load(online_model_dir)
    assert loaded.models == online_planner.models
    assert loaded.default_models == online_planner.default_models
    for name in online_planner.models:
        a = online_planner.learned(pairs[:, :2], pairs[:, 2:], (name,))
        b = loaded.learned(pairs[:, :2], pairs[:, 2:], (name,))
        np.testing.assert_array_equal(a.h, b.h)
        np.testing.assert_array_equal(a.v, b.v)


def test_every_model_kind_is_trained(online_planner):
    assert set(online_planner.models) == set(KINDS)
    assert online_planner.metadata["checking"].keys() >= set(KINDS)
    assert online_planner.default_models == tuple(online_planner.metadata["selected"])


#: Fields of an :class:`~pkmpipe.ocp.transcription.Evaluation` compared row by row.
EVALUATION_FIELDS = ("X", "Xd", "tau_start", "tau_end", "kappa", "cost_energy", "cost_kinetic")
EVALUATION_FIELDS += ("cost_time", "g", "s", "final")


@pytest.mark.parametrize("models", [("knn",), ("rbf", "knn", "mlp", "nefumop")])
def test_single_moves_and_the_batch_agree(online_planner, monkeypatch, models):
    """One move per call gives the numbers of the same move in a batch of 80 (where numpy's
    batched code paths differ: cumulative sums by a loop, Fortran-ordered joins), on fresh
    moves of which some take the force repair and some still fail verification (margins of
    zero, one repair round): the same plans, figures and verification decisions."""
    from pkmpipe.dataset.pairs import draw_pairs
    from pkmpipe.online import repair

    tight = online_planner.config.replace(
        online=dataclasses.replace(
            online_planner.config.online, speed_margin=0.0, force_margin=0.0, repair_rounds=1
        )
    )
    planner = MultiStagePlanner(tight, online_planner.proposals, default_models=models)
    stretched: list[int] = []
    stretch = repair.stretch_periods

    def counted(h, *args, **kwargs):
        stretched.append(h.shape[0])
        return stretch(h, *args, **kwargs)

    monkeypatch.setattr(repair, "stretch_periods", counted)
    pairs = draw_pairs(80, 313, tight.workspace)
    batch = planner.learned(pairs[:, :2], pairs[:, 2:])
    assert sum(stretched) > 0  # the repair ran in the batch
    n_batch = len(stretched)
    for i, pair in enumerate(pairs):
        one = planner.learned(pair[:2], pair[2:])
        np.testing.assert_allclose(one.h[0], batch.h[i], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(one.v[0], batch.v[i], rtol=1e-12, atol=1e-13)
        for f in EVALUATION_FIELDS:
            a, b = getattr(one.evaluation, f)[0], getattr(batch.evaluation, f)[i]
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-11, err_msg=f)
        sa, sb = one.scores, batch.scores
        for f in ("cost", "cost_energy", "cost_kinetic", "cost_time"):
            np.testing.assert_allclose(getattr(sa, f)[0], getattr(sb, f)[i], rtol=1e-12)
        assert sa.violations.keys() == sb.violations.keys()
        for k in sa.violations:
            np.testing.assert_allclose(sa.violations[k][0], sb.violations[k][i], atol=1e-12)
        assert sa.active_of(0) == sb.active_of(i)
        assert bool(sa.feasible[0]) == bool(sb.feasible[i])  # the same decision
        assert one.model[0] == batch.model[i]
        np.testing.assert_array_equal(one.candidate_feasible[:, 0], batch.candidate_feasible[:, i])
    assert len(stretched) > n_batch  # ... and for single moves
    failed = np.flatnonzero(~batch.feasible)
    assert 0 < failed.size < len(pairs)  # both outcomes occur
    # the moves that fail verification are refined, alone or in the batch
    rows = np.concatenate([failed[:2], np.flatnonzero(batch.feasible)[:1]])
    together = planner.plan(pairs[rows, :2], pairs[rows, 2:], refine=True)
    for j, i in enumerate(rows):
        (alone,) = planner.plan(pairs[i, :2], pairs[i, 2:], refine=True)
        assert alone.stage == together[j].stage == ("learned" if batch.feasible[i] else "refined")
        assert alone.learned_feasible == together[j].learned_feasible
        np.testing.assert_allclose(alone.learned_cost, together[j].learned_cost, rtol=1e-12)


def test_a_model_of_another_problem_is_refused(online_model_dir):
    other = Config().with_overrides(["limits.v_max=0.3"])
    with pytest.raises(ConfigError, match=r"limits\.v_max: 0\.2 -> 0\.3"):
        MultiStagePlanner.load(online_model_dir, other)
    heavy = Config().with_overrides(["machine.m_ee=250"])
    with pytest.raises(ConfigError, match=r"another machine or problem \(machine\.m_ee"):
        MultiStagePlanner.load(online_model_dir, heavy)
    # other planner settings are taken
    loaded = MultiStagePlanner.load(
        online_model_dir, Config().with_overrides(["online.speed_margin=0.02"])
    )
    assert loaded.config.online.speed_margin == 0.02


def test_a_folder_without_proposals_is_an_artifact_error(tmp_path):
    with pytest.raises(ArtifactError, match="no proposal models"):
        MultiStagePlanner.load(tmp_path)


@pytest.mark.parametrize(
    ("starts", "goals", "match"),
    [
        ([0.9, -1.0], [0.0, -1.2], r"starts\[0\] = \(0\.9, -1\.0\) is outside the workspace"),
        ([[0.0, -1.0], [0.1, -1.1]], [[0.2, -1.2], [0.1, -0.5]], r"goals\[1\] = .* outside"),
        ([0.0, -1.0, 3.0], [0.0, -1.2], r"starts has shape \(3,\)"),
        ([0.0, np.nan], [0.0, -1.2], r"starts\[0\].*outside the workspace"),
    ],
)
def test_bad_moves_are_named(online_planner, starts, goals, match):
    with pytest.raises(ConfigError, match=match):
        online_planner.plan(starts, goals)


def test_coincident_move_and_unknown_model(online_planner):
    with pytest.raises(DataError, match="start and goal coincide"):
        online_planner.plan([0.1, -1.0], [0.1, -1.0])
    with pytest.raises(ConfigError, match="models = \\['foo'\\]"):
        online_planner.plan([0.1, -1.0], [0.3, -1.0], models=["foo"])
    with pytest.raises(ConfigError, match="refine = 'sometimes'"):
        online_planner.plan([0.1, -1.0], [0.3, -1.0], refine="sometimes")  # type: ignore[arg-type]


def test_an_edited_model_file_is_refused(online_planner, tmp_path):
    from pkmpipe.online.training import save_planner

    save_planner(online_planner, tmp_path)
    path = tmp_path / "proposal" / "rbf.npz"
    data = bytearray(path.read_bytes())
    data[-20] ^= 0xFF
    path.write_bytes(bytes(data))
    with pytest.raises(ArtifactError, match=r"rbf\.npz does not match the SHA-256"):
        MultiStagePlanner.load(tmp_path)
