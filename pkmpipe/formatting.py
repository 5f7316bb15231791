"""How numbers and tables of text are written in the reports and the command-line tables: one
home for it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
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


def speed_unit_text(units: Sequence[str]) -> str:
    """The rates of the distinct ``units``, as :func:`unit_text` (``m/s`` or ``m/s, rad/s``)."""
    return ", ".join(f"{u}/s" for u in sorted(set(units)))


@dataclass(frozen=True)
class TextTable:
    """A table of text cells: ``header`` the column titles, ``rows`` as many cells each;
    ``short_header`` the narrower titles a console table shows instead, where they differ."""

    header: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    short_header: tuple[str, ...] | None = None

    @classmethod
    def of(
        cls,
        header: Sequence[str],
        rows: Sequence[Sequence[str]],
        short_header: Sequence[str] | None = None,
    ) -> TextTable:
        """The table of these titles and cells (any sequences)."""
        short = None if short_header is None else tuple(short_header)
        return cls(tuple(header), tuple(tuple(r) for r in rows), short)

    @property
    def console_header(self) -> tuple[str, ...]:
        """The column titles of the console table."""
        return self.short_header or self.header
