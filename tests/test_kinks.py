"""The kinks of the augmented Lagrangian in ALD's Newton model (``pkmpipe.ald.kinks``): the
step of a hand-solved piecewise model, the model's algebra against the penalty written out, and
the constraint gradients against central differences of the evaluation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from pkmpipe.ald import BatchSolver
from pkmpipe.ald.kinks import Kinks, near_kinks
from pkmpipe.ald.state import ALParams
from pkmpipe.ald.trust_region import ReducedModel, kink_step
from pkmpipe.config import load_config
from pkmpipe.ocp.problem import make_problem

STEWART_TOML = Path(__file__).resolve().parent.parent / "configs" / "stewart.toml"
f64 = torch.float64


def _kinks(t, a, mu) -> Kinks:
    t = torch.as_tensor(t, dtype=f64)
    return Kinks(t <= 0, t, torch.as_tensor(a, dtype=f64), torch.as_tensor(mu, dtype=f64))


def test_the_kink_step_lands_on_the_minimizer_of_the_piecewise_model():
    # f(x) = -x + x²/2 + max(0, t + mu x)² / (2 mu), x the first of three variables (the third
    # held by A, the second free and flat): the smooth model steps to x = 1, across the kink at
    # x = 0.1; the piecewise model's minimizer, by hand: -1 + x + (mu x + t) = 0
    mu, t = 100.0, -10.0
    g = torch.tensor([[-1.0, 0.0, 0.0]], dtype=f64)
    H = torch.diag(torch.tensor([1.0, 1.0, 1.0], dtype=f64))[None]
    A = torch.tensor([[[0.0, 0.0, 1.0]]], dtype=f64)
    free = torch.ones(1, 3, dtype=f64)
    radius = torch.tensor([10.0], dtype=f64)
    d0 = ReducedModel.of(g, H, A, free).step(radius)
    np.testing.assert_allclose(d0[0].numpy(), [1.0, 0.0, 0.0], atol=1e-12)
    kinks = _kinks([[t]], [[[1.0, 0.0, 0.0]]], [mu])
    d, *_ = kink_step(kinks, d0, g, H, A, free, radius, None)
    np.testing.assert_allclose(d[0].numpy(), [(1.0 - t) / (1.0 + mu), 0.0, 0.0], atol=1e-12)
    # within a radius short of the kink the kink adds nothing: the step is the radius
    small = torch.tensor([0.05], dtype=f64)
    d, *_ = kink_step(kinks, ReducedModel.of(g, H, A, free).step(small), g, H, A, free, small, None)
    np.testing.assert_allclose(d[0].numpy(), [0.05, 0.0, 0.0], atol=1e-12)


def test_the_kink_step_stays_in_its_region_and_on_the_final_state():
    rng = np.random.default_rng(3)
    b, n, m, k = 4, 9, 2, 5
    M = rng.normal(size=(b, n, n))
    H = torch.as_tensor(M + M.transpose(0, 2, 1), dtype=f64)  # indefinite
    g = torch.as_tensor(rng.normal(size=(b, n)), dtype=f64)
    A = torch.as_tensor(rng.normal(size=(b, m, n)), dtype=f64)
    free = torch.ones(b, n, dtype=f64)
    radius = torch.as_tensor(rng.uniform(0.1, 2.0, b), dtype=f64)
    kinks = _kinks(-rng.uniform(0.0, 1.0, (b, k)), rng.normal(size=(b, k, n)), np.full(b, 10.0))
    D = torch.as_tensor(rng.uniform(0.5, 2.0, (b, n)), dtype=f64)
    for scale in (None, D):
        gS, HS, AS = (
            (g, H, A)
            if scale is None
            else (g / D, H / (D[:, :, None] * D[:, None]), A / D[:, None])
        )
        d0 = ReducedModel.of(gS, HS, AS, free).step(radius)
        d0 = d0 if scale is None else d0 / D
        d, *_ = kink_step(kinks, d0, g, H, A, free, radius, scale)
        size = d.norm(dim=-1) if scale is None else (d * D).norm(dim=-1)
        assert torch.all(size <= radius * (1 + 1e-9))
        assert float((A @ d[..., None]).abs().max()) < 1e-10


def test_the_kink_model_is_the_penalty_written_out():
    rng = np.random.default_rng(4)
    b, n, k = 3, 6, 4
    kinks = _kinks(-rng.uniform(0, 2, (b, k)), rng.normal(size=(b, k, n)), [5.0, 10.0, 50.0])
    g = torch.as_tensor(rng.normal(size=(b, n)), dtype=f64)
    M = rng.normal(size=(b, n, n))
    H = torch.as_tensor(M @ M.transpose(0, 2, 1), dtype=f64)
    for _ in range(20):
        d = torch.as_tensor(rng.normal(size=(b, n)), dtype=f64)
        cross = kinks.crossing(d)
        g2, H2 = kinks.model(g, H, cross)

        def quad(gg, HH, d=d):
            return (gg * d).sum(-1) + 0.5 * (d * (HH @ d[..., None])[..., 0]).sum(-1)

        t, a, mu = kinks.t.numpy(), kinks.a.numpy(), kinks.mu.numpy()
        written = [
            sum(max(0.0, t[r, i] + mu[r] * a[r, i] @ d[r].numpy()) ** 2 for i in range(k))
            / (2 * mu[r])
            for r in range(b)
        ]
        const = (cross.to(f64) * kinks.t**2).sum(-1) / (2.0 * kinks.mu)
        np.testing.assert_allclose(kinks.penalty(d).numpy(), written, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(
            (quad(g2, H2) + const).numpy(), (quad(g, H) + kinks.penalty(d)).numpy(), rtol=1e-10
        )


def test_the_kink_gradients_match_central_differences_on_the_platform():
    cfg = load_config(STEWART_TOML, ["problem.N=4"])
    solver = BatchSolver([make_problem(cfg)])
    from pkmpipe.ocp.initial import initial_guess

    h, v = initial_guess(solver.problems[0])
    z = torch.as_tensor(np.concatenate([h, v.ravel()]), dtype=f64)[None]
    m = solver.layout.n_ineq
    with torch.no_grad():
        g0 = solver.evaluate(z, solver.data).g
    mu = torch.tensor([10.0], dtype=f64)
    # multipliers that put every constraint just inside the band: t = -mu band / 2
    band = 0.5
    rho = (-mu[:, None] * g0 - 0.5 * mu[:, None] * band).clamp(min=0.0)
    prm = ALParams(solver.data, rho, torch.zeros(1, 0, dtype=f64), mu)
    kinks = near_kinks(solver, z, prm, band)
    assert kinks is not None
    assert int(kinks.mask.sum()) > 10
    eps = 1e-6
    rows = np.flatnonzero(kinks.mask[0].numpy())[:: max(1, int(kinks.mask.sum()) // 12)]
    for j in range(z.shape[1]):
        e = torch.zeros_like(z)
        e[0, j] = eps
        with torch.no_grad():
            fd = (solver.evaluate(z + e, solver.data).g - solver.evaluate(z - e, solver.data).g) / (
                2 * eps
            )
        np.testing.assert_allclose(
            kinks.a[0, rows, j].numpy(),
            fd[0, rows].numpy(),
            rtol=1e-5,
            atol=1e-6 * max(1.0, math.sqrt(m)),
        )
