"""The Stewart platform's closed-form derivatives against automatic differentiation.

- :func:`pkmpipe.machine.stewart_derivatives.inverse_dynamics_derivatives`: leg forces, their
  Jacobian and weighted Hessian against autograd of the machine's own
  :meth:`~pkmpipe.machine.stewart.Stewart.inverse_dynamics` (its Newton–Euler pass), on random
  states, for several designs (off-centre platform mass, no gravity, no friction).
- :func:`pkmpipe.ocp.stewart_derivatives.period_al_derivatives_stewart`: the per-period AL block
  against :func:`pkmpipe.ocp.period_autodiff.period_al_derivatives_autodiff` (reverse-over-reverse
  through ``evaluate_periods`` and ``step_exact``) and its value against the AL of
  ``evaluate_periods`` written here, at initial guesses and perturbed points with random
  multipliers that make force, velocity, workspace, conditioning and passage rows active.
"""

from __future__ import annotations

import pytest
import torch
from period_points import random_iterate

from pkmpipe.config import load_config
from pkmpipe.dataset.pairs import admissible_ends, draw_pairs
from pkmpipe.machine.stewart import Stewart
from pkmpipe.machine.stewart_derivatives import inverse_dynamics_derivatives
from pkmpipe.ocp.period_autodiff import period_al_derivatives_autodiff
from pkmpipe.ocp.problem import PlanningProblem, make_problem
from pkmpipe.ocp.stewart_derivatives import period_al_derivatives_stewart
from pkmpipe.ocp.transcription import DTYPE

#: Relative agreement (per period: to the largest entry of its gradient / Hessian block).
REL = 1e-9
CONFIG = "configs/stewart.toml"
#: Noise on the initial guesses' X, Ẋ, v at the perturbed points (m, rad; m/s, rad/s; m/s², rad/s²).
PERTURB = (0.02, 0.05, 0.5)


def _states(m: Stewart, P: int, seed: int) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)

    def normal(scale: float) -> torch.Tensor:
        return scale * torch.randn(P, 6, dtype=DTYPE, generator=g)

    X = torch.tensor(m.home, dtype=DTYPE) + normal(0.1)
    # joint speeds ~ eps_f: the dry friction's curvature is exercised
    return X, normal(0.05), normal(3.0), normal(1.0)


@pytest.mark.parametrize(
    "design",
    [{}, {"com": (0.05, -0.03, 0.02)}, {"g": 0.0}, {"F_c": 0.0, "F_v": 0.0}, {"m_cyl": 0.0}],
)
def test_inverse_dynamics_derivatives_match_autograd(design: dict) -> None:
    m = Stewart(**design)
    X, Xd, A, c = _states(m, 40, seed=len(design))
    Z = torch.cat([X, Xd, A], -1).requires_grad_(True)
    tau = m.inverse_dynamics(Z[:, :6], Z[:, 6:12], Z[:, 12:])
    rows = [torch.autograd.grad(tau[:, i].sum(), Z, retain_graph=True)[0] for i in range(6)]
    T_ref = torch.stack(rows, 1)  # (P, 6, 18)
    (G,) = torch.autograd.grad((tau * c).sum(), Z, create_graph=True)
    cols = [torch.autograd.grad(G[:, j].sum(), Z, retain_graph=True)[0] for j in range(18)]
    H_ref = torch.stack(cols, 1)  # (P, 18, 18)
    r = inverse_dynamics_derivatives(m, X.T, Xd.T, A.T, lambda t: c.T.contiguous())
    tau = tau.detach()
    assert float((r.tau.T - tau).abs().max() / tau.abs().max()) < 1e-13
    T = r.T.permute(2, 0, 1)
    assert float(((T - T_ref).abs().amax((1, 2)) / T_ref.abs().amax((1, 2))).max()) < REL
    H = r.H.permute(2, 0, 1)
    assert float((H - H.transpose(1, 2)).abs().max()) <= 1e-13 * float(H.abs().max())
    assert float(((H - H_ref).abs().amax((1, 2)) / H_ref.abs().amax((1, 2))).max()) < REL


def test_inverse_dynamics_derivatives_refuse_contact() -> None:
    m = Stewart(C_v=(10.0,) * 6)
    X, Xd, A, c = _states(m, 3, seed=0)
    with pytest.raises(NotImplementedError, match="C_v"):
        inverse_dynamics_derivatives(m, X.T, Xd.T, A.T, lambda t: c.T)
    assert m.period_derivatives() is None
    assert Stewart().period_derivatives() is period_al_derivatives_stewart


def _problems(overrides: list[str], kind: str, n: int = 3) -> list[PlanningProblem]:
    cfg = load_config(CONFIG, overrides=["problem.N=8", *overrides])
    base = load_config(CONFIG, overrides=["problem.N=8"])
    pairs = draw_pairs(n, 0, base.workspace, admissible=admissible_ends(base))
    s, g = pairs[:, :6], pairs[:, 6:]
    if kind == "unchecked":  # the conditioning limits of the case refuse these ends
        return [PlanningProblem(cfg, tuple(a), tuple(b)) for a, b in zip(s, g, strict=True)]
    if kind == "passages":
        return [
            make_problem(cfg, a, b, [0.5 * (a + b), 0.75 * a + 0.25 * b], [2, 5])
            for a, b in zip(s, g, strict=True)
        ]
    energy_only = kind == "energy_only"
    return [make_problem(cfg, a, b, energy_only=energy_only) for a, b in zip(s, g, strict=True)]


CASES = {
    "default": ([], "moves"),
    "left": (["cost.quadrature='left'"], "moves"),
    "energy_only": (["limits.T_max=4.0"], "energy_only"),
    "no_gravity_offset_mass": (["machine.g=0.0", "machine.com=[0.05, -0.03, 0.02]"], "moves"),
    "passages_tol": (["limits.tol_pass=0.01"], "passages"),
    "passages_exact": (["limits.tol_pass=0.0"], "passages"),
    "tight_kappa": (["limits.kappa_max=2.1", "limits.kappa_min=2.0"], "unchecked"),
}


@pytest.mark.parametrize("perturb", [False, True])
@pytest.mark.parametrize("case", list(CASES))
def test_period_derivatives_match_autodiff(case: str, perturb: bool) -> None:
    overrides, kind = CASES[case]
    it = random_iterate(_problems(overrides, kind), len(case), PERTURB if perturb else None)
    tr, (rho, sigma, mu, weights) = it.tr, it.multipliers
    ev = it.evaluation()
    if perturb:
        active = torch.relu(rho + mu[:, None] * ev.g) > 0
        kinds = ["force", "velocity", "workspace"]
        kinds += ["conditioning"] if kind == "unchecked" else []
        kinds += ["passage"] if case == "passages_tol" else []
        for name in kinds:  # the penalty's second branch is really exercised, row kind by kind
            assert bool(active[:, tr.layout().ineq[name]].any()), name
    args = it.args
    f_ref, g_ref, H_ref = period_al_derivatives_autodiff(*args)
    f, g, H = period_al_derivatives_stewart(*args)
    assert g.shape == g_ref.shape
    assert H.shape == H_ref.shape
    # the value, against the AL of evaluate_periods written here (SPEC §5)
    t = torch.relu(rho + mu[:, None] * ev.g)
    al = ev.cost + (sigma * ev.s).sum(-1) + 0.5 * mu * (ev.s**2).sum(-1)
    al = al + (weights * (t * t - rho * rho)).sum(-1) / (2.0 * mu)
    assert float(((f - al).abs() / al.abs()).max()) < 1e-12
    assert float(((f - f_ref).abs() / f_ref.abs()).max()) < 1e-12
    assert float(((g - g_ref).abs().amax(-1) / g_ref.abs().amax(-1)).max()) < REL
    assert float(((H - H_ref).abs().amax((-1, -2)) / H_ref.abs().amax((-1, -2))).max()) < REL
    assert float((H - H.transpose(-1, -2)).abs().max()) <= 1e-12 * float(H.abs().max())


def test_period_derivatives_refuse_the_travel_time_row() -> None:
    *args, weights = random_iterate(_problems([], "moves"), seed=1, scale=None).args
    with pytest.raises(ValueError, match="travel-time row"):
        period_al_derivatives_stewart(*args, torch.ones_like(weights))
