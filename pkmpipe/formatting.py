"""How numbers are written in the reports and the command-line tables: one home for it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

#: What stands for a missing value (``None``, NaN, infinity).
MISSING = "–"


def number(v: Any, spec: str = ".4g") -> str:
    """``v`` in ``spec`` (``.4g``): ``–`` for ``None``, NaN or infinity, ``yes``/``no`` for a
    boolean, ``a; b`` for a list, ``str(v)`` for anything else."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return MISSING
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return format(v, spec)
    if isinstance(v, list):
        return "; ".join(number(x, spec) for x in v)
    return str(v)


def sci(v: Any) -> str:
    """``v`` in scientific notation with two digits (``1.2e-05``), as :func:`number`."""
    return number(v, ".1e")


def unit_text(units: Sequence[str]) -> str:
    """The distinct ``units``, sorted, comma-separated (``m`` or ``m, rad``)."""
    return ", ".join(sorted(set(units)))
