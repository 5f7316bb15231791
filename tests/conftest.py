"""Shared fixtures: the default configuration, its machine and a seeded generator."""

from __future__ import annotations

import numpy as np
import pytest

from pkmpipe.config import Config, MachineConfig


@pytest.fixture
def config() -> Config:
    """The default configuration (SPEC defaults)."""
    return Config()


@pytest.fixture
def machine(config: Config) -> MachineConfig:
    """The default machine (SPEC §1–2)."""
    return config.machine


@pytest.fixture
def rng() -> np.random.Generator:
    """A seeded generator: every run draws the same points."""
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def short_pairs() -> np.ndarray:
    """8 short moves (m), ``(8, 4)``: x0, y0, xT, yT; the split (seed 2024) puts 6 in train, 1
    in test, 1 in check. The data set of the small pipelines (``pkm execute``, ``evaluate``)."""
    return np.array(
        [
            [-0.5, -1.5, -0.1, -1.3],
            [0.2, -1.0, 0.5, -1.3],
            [-0.3, -0.9, 0.0, -1.2],
            [0.4, -1.6, 0.1, -1.3],
            [-0.6, -1.2, -0.3, -1.5],
            [0.0, -1.5, 0.3, -1.1],
            [0.5, -0.9, 0.2, -0.8],
            [-0.2, -1.4, 0.2, -1.6],
        ]
    )


# --- the online planner (SPEC §10): a small data set of whole moves, shared ------------------


@pytest.fixture(scope="session")
def online_moves():
    """48 moves by SPEC §6's rule (seed 11) planned by ALD, split 36 train / 6 check / 6 test:
    a small data set of whole moves for the multi-stage planner's tests."""
    import warnings

    from pkmpipe.ald import solve_batch
    from pkmpipe.dataset.pairs import draw_pairs
    from pkmpipe.exceptions import ConvergenceWarning
    from pkmpipe.ocp.problem import make_problem
    from pkmpipe.online.training import MoveData

    cfg = Config()
    pairs = draw_pairs(48, 11, cfg.workspace)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        results = solve_batch([make_problem(cfg, p[:2], p[2:]) for p in pairs])
    ok = np.array([r.success for r in results])
    split = np.array(["train"] * 36 + ["check"] * 6 + ["test"] * 6, dtype=object)
    return MoveData(
        traj_id=np.flatnonzero(ok),
        split=split[ok],
        starts=pairs[ok, :2],
        goals=pairs[ok, 2:],
        h=np.array([r.trajectory.h for r in results])[ok],
        v=np.array([r.trajectory.v for r in results])[ok],
        cost=np.array([r.cost for r in results])[ok],
        n_excluded=int((~ok).sum()),
    )


@pytest.fixture(scope="session")
def online_config() -> Config:
    return Config().with_overrides(["online.mlp_epochs=300"])


@pytest.fixture(scope="session")
def online_planner(online_moves, online_config):
    from pkmpipe.online.training import fit_planner

    return fit_planner(online_moves, online_config)


@pytest.fixture(scope="session")
def online_model_dir(online_planner, tmp_path_factory):
    """A model folder holding only the proposal models (``DIR/proposal``)."""
    from pkmpipe.online.training import save_planner

    d = tmp_path_factory.mktemp("online_model")
    save_planner(online_planner, d)
    return d
