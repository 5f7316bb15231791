"""Every benchmark module imports: ``make bench`` runs them rarely, and a moved helper must
break the tests, not the next benchmark run."""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
# `bench` is not an installed package: `make bench` runs it from the checkout's root
if str(BENCH.parent) not in sys.path:
    sys.path.insert(0, str(BENCH.parent))


@pytest.mark.parametrize("name", sorted(p.stem for p in BENCH.glob("*.py") if p.stem != "__init__"))
def test_benchmark_module_imports(name: str) -> None:
    module = importlib.import_module(f"bench.{name}")
    assert callable(getattr(module, "main", None)), f"bench.{name} has no main()"
