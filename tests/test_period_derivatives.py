"""Closed-form period derivatives of the AL against autodiff of the transcription itself.

Reference: the per-period augmented Lagrangian written again here from
``evaluate_periods`` + ``step_exact`` and the AL formula, differentiated by
``torch.autograd.functional.hessian`` over all periods at once (so the block-diagonal
structure is checked too, not assumed). Points: the initial guesses of real problems,
perturbed, with random multipliers that make many inequality rows active.
"""

from __future__ import annotations

import pytest
import torch
from period_points import evaluation, random_iterate, split

from pkmpipe.config import Config, load_config
from pkmpipe.ocp.period_autodiff import period_al_derivatives_autodiff
from pkmpipe.ocp.period_derivatives import period_al_derivatives
from pkmpipe.ocp.problem import (
    CIRCLE_START,
    PAPER_PASSAGES,
    PlanningProblem,
    circle_passages,
    make_problem,
)
from pkmpipe.ocp.transcription import DTYPE

#: Relative agreement with autodiff (value, gradient, Hessian blocks).
REL = 1e-9
#: Noise on the initial guesses' X, Ẋ, v (m, m/s, m/s²): |q̇| ~ eps_f, the dry friction is curved.
PERTURB = (0.01, 0.01, 0.1)

MOVES = [((-0.7, -1.1), (0.7, -1.6)), ((0.3, -0.9), (-0.5, -1.5)), ((0.6, -1.7), (0.55, -0.8))]


def _problems(
    cfg: Config, passages: bool = False, circle: bool = False, unchecked: bool = False
) -> list[PlanningProblem]:
    if unchecked:  # moves that start or end where make_problem refuses them (kappa > kappa_max)
        return [PlanningProblem(cfg, s, g) for s, g in MOVES]
    if circle:
        pts, idx = circle_passages(cfg.problem.N)
        return [make_problem(cfg, CIRCLE_START, CIRCLE_START, pts, idx)] * 2
    if passages:
        return [
            make_problem(cfg, passages=PAPER_PASSAGES),
            make_problem(cfg, (-0.6, -1.0), (0.6, -1.5), PAPER_PASSAGES),
        ]
    return [make_problem(cfg, s, g) for s, g in MOVES]


def _reference_al(tr, U, data, rho, sigma, mu, weights):
    """The AL per row, written from the transcription (SPEC §5)."""
    ev = evaluation(tr, *split(U), data)
    val = ev.cost_energy + ev.cost_kinetic + ev.cost_time
    val = val + (sigma * ev.s).sum(-1) + 0.5 * mu * (ev.s**2).sum(-1)
    t = torch.relu(rho + mu[:, None] * ev.g)
    return val + (weights * (t**2 - rho**2)).sum(-1) / (2.0 * mu)


def _check(
    problems: list[PlanningProblem], seed: int = 0, masked: tuple[str, ...] = ()
) -> dict[str, float]:
    """Max relative errors of value, gradient and Hessian; the rows of ``masked`` kinds weigh 0."""
    it = random_iterate(problems, seed, PERTURB)
    tr, data, U, (rho, sigma, mu, weights) = it.tr, it.data, it.U, it.multipliers
    for kind in masked:
        weights[tr.layout().ineq[kind]] = 0.0
    b, N, _ = U.shape
    share = float((torch.relu(rho + mu[:, None] * it.evaluation().g) > 0).to(DTYPE).mean())
    assert share > 0.2, share  # the penalty's second branch is really exercised

    def total(flat: torch.Tensor) -> torch.Tensor:
        return _reference_al(tr, flat.reshape(b, N, 7), data, rho, sigma, mu, weights).sum()

    flat = U.reshape(-1).clone().requires_grad_(True)
    f_ref = _reference_al(tr, U, data, rho, sigma, mu, weights)
    (g_ref,) = torch.autograd.grad(total(flat), flat)
    H_full = torch.autograd.functional.hessian(total, U.reshape(-1), vectorize=True)
    H_full = H_full.reshape(b, N, 7, b, N, 7)
    blocks = torch.stack(
        [torch.stack([H_full[i, k, :, i, k, :] for k in range(N)]) for i in range(b)]
    )
    # nothing outside the period blocks
    off = H_full.clone()
    for i in range(b):
        for k in range(N):
            off[i, k, :, i, k, :] = 0.0
    assert float(off.abs().max()) == 0.0

    with torch.no_grad():
        f, g, H = period_al_derivatives(*it.args)
    assert f.shape == (b,)
    assert g.shape == (b, N, 7)
    assert H.shape == (b, N, 7, 7)
    assert torch.equal(H, H.transpose(-1, -2))
    g_ref = g_ref.reshape(b, N, 7)
    err = {
        "value": float(((f - f_ref).abs() / f_ref.abs()).max()),
        # per period: relative to the largest entry of that period's gradient / Hessian block
        "grad": float(((g - g_ref).abs().amax(-1) / g_ref.abs().amax(-1)).max()),
        "hess": float(((H - blocks).abs().amax((-1, -2)) / blocks.abs().amax((-1, -2))).max()),
    }
    assert err["value"] < REL, err
    assert err["grad"] < REL, err
    assert err["hess"] < REL, err
    return err


CASES = {
    "default": ([], {}),
    "left": (["cost.quadrature='left'"], {}),
    "friction_gravity": (
        [
            "machine.g_y=-9.81",
            "machine.F_v=300.0",
            "machine.F_c=60.0",
            "limits.tau_max=[20000.0, 20000.0]",
            "limits.tau_min=[-20000.0, -20000.0]",
        ],
        {},
    ),
    "mass": (["machine.m_ee=250.0"], {}),
    "contact": (["machine.C_v=[400.0, 250.0]", "machine.C_d=[30.0, 20.0]"], {}),
    "contact_left": (
        ["machine.C_v=[400.0, 250.0]", "machine.C_d=[30.0, 20.0]", "cost.quadrature='left'"],
        {},
    ),
    "passages_tol": ([], {"passages": True}),
    "passages_exact": (["limits.tol_pass=0.0"], {"passages": True}),
    "circle_exact": (["limits.tol_pass=0.0"], {"circle": True}),
    "circle_tol": (["cost.quadrature='left'"], {"circle": True}),
    "tight_kappa": (["limits.kappa_max=4.1", "limits.kappa_min=4.0"], {"unchecked": True}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_matches_autodiff(case: str) -> None:
    overrides, kw = CASES[case]
    cfg = load_config(overrides=overrides)
    _check(_problems(cfg, **kw), seed=len(case))


def test_energy_only() -> None:
    cfg = Config()
    _check([make_problem(cfg, s, g, energy_only=True) for s, g in MOVES], seed=7)


def test_masked_rows() -> None:
    """A 0 weight removes a row (the solver masks the travel time; here more kinds)."""
    problems = _problems(Config(), passages=True)
    _check(problems, seed=3, masked=("force", "velocity", "passage"))
    it = random_iterate(problems, 3, PERTURB)
    _, _, H = period_al_derivatives(*it.args)
    it.weights[it.tr.layout().ineq["force"]] = 0.0
    _, _, H2 = period_al_derivatives(*it.args)
    assert float((H - H2).abs().max()) > 1e-3 * float(H.abs().max())


def test_travel_time_row_must_be_masked() -> None:
    *args, weights = random_iterate(_problems(Config()), 4, PERTURB).args
    with pytest.raises(ValueError, match="travel-time row"):
        period_al_derivatives(*args, torch.ones_like(weights))


def test_contact_in_the_dynamics_is_not_covered() -> None:
    cfg = load_config(overrides=["machine.C_v=[10.0, 10.0]", "machine.C_dec=[0.1, 0.1]"])
    it = random_iterate(_problems(cfg), 5, PERTURB)
    with pytest.raises(NotImplementedError, match="C_dec"):
        period_al_derivatives(*it.args)


# --- the generic fallback: automatic differentiation of the same block ----------------------


@pytest.mark.parametrize(
    "case",
    [
        "default",
        "left",
        "friction_gravity",
        "contact",
        "passages_exact",
        "circle_tol",
        "tight_kappa",
    ],
)
def test_autodiff_fallback_matches_the_closed_form(case: str) -> None:
    """The generic fallback (any machine) and the biglide's closed form agree to round-off."""
    overrides, kw = CASES[case]
    cfg = load_config(overrides=overrides)
    args = random_iterate(_problems(cfg, **kw), 11, PERTURB).args
    with torch.no_grad():
        f, g, H = period_al_derivatives(*args)
    f2, g2, H2 = period_al_derivatives_autodiff(*args)
    assert g2.shape == g.shape
    assert H2.shape == H.shape
    assert float(((f - f2).abs() / f.abs()).max()) < 1e-12
    assert float(((g - g2).abs().amax(-1) / g.abs().amax(-1)).max()) < 1e-12
    assert float(((H - H2).abs().amax((-1, -2)) / H.abs().amax((-1, -2))).max()) < 1e-12


def test_autodiff_fallback_refuses_the_travel_time_row() -> None:
    *args, weights = random_iterate(_problems(Config()), 4, PERTURB).args
    with pytest.raises(ValueError, match="travel-time row"):
        period_al_derivatives_autodiff(*args, torch.ones_like(weights))
