"""pkmpipe.records: typed records to and from the plain mappings of a JSON artifact."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import pytest

from pkmpipe.artifacts import json_ready
from pkmpipe.records import Skipped, from_dict, to_dict


@dataclass(frozen=True)
class Inner:
    a: float
    names: tuple[str, ...]


@dataclass(frozen=True)
class Outer:
    n: int
    inner: Inner
    per: dict[str, Inner]
    case: Inner | Skipped
    points: tuple[tuple[float, ...], ...] = ()
    extra: float | None = None
    tags: dict[str, int] = field(default_factory=dict)


def _through_json(record: object) -> dict:
    return json.loads(json.dumps(json_ready(to_dict(record)), allow_nan=False))


def test_a_record_survives_json() -> None:
    r = Outer(
        3,
        Inner(1.5, ("x", "y")),
        {"p": Inner(-2.0, ())},
        Skipped("no reason"),
        ((0.1, 0.2), (0.3, 0.4)),
        7.0,
        {"k": 2},
    )
    d = _through_json(r)
    assert d["case"] == {"skipped": "no reason"}
    assert d["inner"] == {"a": 1.5, "names": ["x", "y"]}
    assert from_dict(Outer, d) == r


def test_nan_and_missing_values() -> None:
    r = Outer(1, Inner(math.nan, ()), {}, Inner(math.inf, ("z",)))
    d = _through_json(r)
    assert "extra" not in d  # None (not computed) is left out ...
    assert d["inner"]["a"] is None  # ... NaN is written as null
    back = from_dict(Outer, d)
    assert math.isnan(back.inner.a)
    assert back.extra is None
    assert isinstance(back.case, Inner)
    assert math.isnan(back.case.a)
    # a present null in an optional float is NaN, not "not computed"
    assert math.isnan(from_dict(Outer, {**d, "extra": None}).extra)  # type: ignore[arg-type]


def test_unknown_keys_are_ignored_and_missing_required_ones_named() -> None:
    d = _through_json(Outer(2, Inner(0.0, ()), {}, Skipped("s")))
    assert from_dict(Outer, {**d, "later": 1}).n == 2
    del d["inner"]
    with pytest.raises(KeyError, match=r"Outer\.inner"):
        from_dict(Outer, d)
