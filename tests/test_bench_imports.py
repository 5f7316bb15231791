"""Every benchmark module imports: ``make bench`` runs them rarely, and a moved helper must
break the tests, not the next benchmark run."""

from __future__ import annotations

import importlib
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"


@pytest.mark.parametrize("name", sorted(p.stem for p in BENCH.glob("*.py") if p.stem != "__init__"))
def test_benchmark_module_imports(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    # `bench` is not installed (pyproject packages pkmpipe and cli): import it from the checkout
    monkeypatch.syspath_prepend(str(BENCH.parent))
    module = importlib.import_module(f"bench.{name}")
    assert callable(getattr(module, "main", None)), f"bench.{name} has no main()"
