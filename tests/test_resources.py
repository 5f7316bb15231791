"""Memory estimates of an ALD solve and the check before a batch is allocated."""

from __future__ import annotations

import pytest

from pkmpipe import resources
from pkmpipe.exceptions import ConfigError
from pkmpipe.resources import BYTES_PER_N2, check_solve_memory, solve_memory


def test_the_estimate_grows_as_n_squared_and_with_the_batch() -> None:
    one = solve_memory(100)
    assert solve_memory(200) - resources.BYTES_PER_TRAJECTORY == 4 * (
        one - resources.BYTES_PER_TRAJECTORY
    )
    assert solve_memory(100, batch=7) == 7 * one
    assert (
        solve_memory(100, variables=6) - resources.BYTES_PER_TRAJECTORY == 4 * BYTES_PER_N2 * 100**2
    )


def test_available_memory_is_positive_here() -> None:
    have = resources.available_memory()
    assert have is None or have > 0


def test_a_batch_beyond_the_available_memory_is_refused_in_one_line(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(resources, "available_memory", lambda: 2**30)
    check_solve_memory(500, 1)  # ~0.24 GiB: fine
    with pytest.raises(
        ConfigError,
        match=r"problem\.N = 500 needs about 4\.7 GiB for ALD \(2 "
        r"workers x 10 trajectories x 1000 B x N²\), but 1\.0 GiB are available: "
        r"lower problem\.N, solver\.batch_size or --jobs",
    ):
        check_solve_memory(500, 10, workers=2)


def test_solve_refuses_before_allocating(monkeypatch: pytest.MonkeyPatch) -> None:
    from pkmpipe.ald import solve
    from pkmpipe.config import Config
    from pkmpipe.ocp.problem import PAPER_GOAL, PAPER_START, make_problem

    monkeypatch.setattr(resources, "available_memory", lambda: 10 * 2**20)
    problem = make_problem(Config().with_overrides(["problem.N=200"]), PAPER_START, PAPER_GOAL)
    with pytest.raises(ConfigError, match=r"problem\.N = 200 needs about 39 MiB .* 10 MiB are"):
        solve(problem)
