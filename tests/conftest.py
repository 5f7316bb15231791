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
