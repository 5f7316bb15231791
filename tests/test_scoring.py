"""Verification of a plan (``pkmpipe.ocp.scoring``) and the transcription on numpy.

The figures are recomputed independently (a step-by-step rollout, the machine's inverse
dynamics, the limits written out); an ALD result reports exactly what ``score`` gives for its
plan; the numpy and torch backends of the transcription agree.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from pkmpipe.ald import solve
from pkmpipe.config import Config
from pkmpipe.exceptions import ConvergenceWarning
from pkmpipe.machine import inverse_dynamics
from pkmpipe.ocp.problem import make_problem
from pkmpipe.ocp.scoring import FEASIBLE_TOL, score
from pkmpipe.ocp.transcription import DTYPE, BatchData, Transcription, evaluate

N = 20


def _plans(rng, B=6, amp=0.25):
    """Bounded excursions (waves) that push speeds and forces past their limits for some."""
    h = rng.uniform(0.1, 0.6, (B, N))
    t = np.concatenate([np.zeros((B, 1)), np.cumsum(h, 1)[:, :-1]], 1)[..., None]
    w = 2 * np.pi / h.sum(1)[:, None, None]
    v = amp * np.linspace(0.2, 2.0, B)[:, None, None] * np.cos(w * t) * np.array([0.8, 0.6])
    h[0, 3] = 0.8  # a period above h_max
    S = np.tile([[-0.2, -1.2]], (B, 1))
    return h, v, S, S + 0.1


def _independent(cfg: Config, h, v, S, G):
    lim = cfg.limits
    B = h.shape[0]
    X = np.zeros((B, N + 1, 2))
    Xd = np.zeros((B, N + 1, 2))
    X[:, 0] = S
    for k in range(N):
        hk = h[:, k, None]
        X[:, k + 1] = X[:, k] + hk * Xd[:, k] + 0.5 * hk * hk * v[:, k]
        Xd[:, k + 1] = Xd[:, k] + hk * v[:, k]
    tau = np.concatenate(
        [
            inverse_dynamics(X[:, :-1], Xd[:, :-1], v, cfg.machine),
            inverse_dynamics(X[:, 1:], Xd[:, 1:], v, cfg.machine),
        ],
        1,
    )
    tmax, tmin = np.array(lim.tau_max), np.array(lim.tau_min)
    force = np.maximum(((tau - tmax) / tmax).max((1, 2)), ((tmin - tau) / -tmin).max((1, 2)))
    speed = np.abs(Xd[:, 1:N]).max((1, 2)) / lim.v_max - 1.0
    period = np.maximum(lim.h_min - h.min(1), h.max(1) - lim.h_max)
    final = np.abs(np.concatenate([X[:, -1] - G, Xd[:, -1]], 1)).max(1)
    return {
        "force": np.maximum(force, 0),
        "velocity": np.maximum(speed, 0),
        "period": np.maximum(period, 0),
        "final_state": final,
        "travel_time": np.maximum(h.sum(1) / lim.T_max - 1.0, 0),
    }


def test_scores_match_an_independent_computation(rng):
    cfg = Config()
    tr = Transcription(cfg, (), False)
    h, v, S, G = _plans(rng)
    sc = score(tr, h, v, BatchData.from_arrays(S, G))
    ref = _independent(cfg, h, v, S, G)
    for kind, want in ref.items():
        np.testing.assert_allclose(sc.violations[kind], want, rtol=1e-10, atol=1e-12, err_msg=kind)
    assert (sc.violations["velocity"] > 0).any()
    assert (sc.violations["force"] > 0).any()
    assert sc.violations["period"][0] == pytest.approx(0.1)
    assert not sc.feasible.any()  # none of these waves ends at its goal
    assert np.all(sc.worst_scaled_violation >= sc.violations["force"])


def test_numpy_and_torch_transcriptions_agree(rng):
    cfg = Config()
    tr = Transcription(cfg, (), False)
    h, v, S, G = _plans(rng)
    en = evaluate(tr, h, v, BatchData.from_arrays(S, G))
    et = evaluate(
        tr,
        torch.as_tensor(h, dtype=DTYPE),
        torch.as_tensor(v, dtype=DTYPE),
        BatchData.from_arrays(S, G, xp=torch),
    )
    for name in (
        "X",
        "Xd",
        "tau_start",
        "tau_end",
        "kappa",
        "cost_energy",
        "cost_kinetic",
        "cost_time",
        "g",
        "final",
    ):
        np.testing.assert_allclose(
            getattr(en, name), getattr(et, name).numpy(), rtol=1e-13, atol=1e-12, err_msg=name
        )
    # the batch-fastest memory layout the online planner uses gives the same numbers
    eF = evaluate(
        tr,
        np.asfortranarray(h),
        np.asfortranarray(v),
        BatchData(
            np.asfortranarray(S),
            np.zeros((len(S), 2), order="F"),
            np.asfortranarray(G),
            np.zeros((len(S), 0, 2)),
        ),
    )
    np.testing.assert_allclose(eF.g, en.g, rtol=0, atol=1e-14)  # summation order aside
    np.testing.assert_allclose(eF.X, en.X, rtol=0, atol=1e-15)


def test_an_ald_result_reports_what_score_gives():
    cfg = Config()
    problem = make_problem(cfg, (-0.75, -1.2), (0.75, -1.25))  # the speed limit binds
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        res = solve(problem)
    tr = res.trajectory
    sc = score(
        Transcription.of(problem),
        tr.h[None],
        tr.v[None],
        BatchData.from_arrays(np.array([problem.start]), np.array([problem.goal])),
    )
    assert sc.violations_of(0) == pytest.approx(res.violations, abs=1e-12)
    # ALD counts a constraint active also where its multiplier is positive: never fewer
    for kind, count in sc.active_of(0).items():
        assert res.active[kind] >= count
    assert sc.active_of(0)["velocity"] > 0
    assert bool(sc.feasible[0])
    assert sc.worst_scaled_violation[0] <= FEASIBLE_TOL
    assert sc.cost[0] == pytest.approx(res.cost, rel=1e-12)
