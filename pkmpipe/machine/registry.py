"""The machines ``machine.kind`` selects, and the configuration defaults each kind brings.

A kind maps to its :class:`~pkmpipe.machine.base.Machine` class (a frozen dataclass whose fields
are the ``machine.*`` keys) and a ``*_DEFAULTS`` mapping ``section -> {key: value}`` of the other
sections' defaults for it (workspace box, limits, ...), in configuration terms (TOML keys).
Classes are imported on first use, so that a kind's module loads only where it is asked for.

The configuration's keys: ``workspace.<name>_min`` / ``<name>_max`` per task coordinate;
``limits.v_max`` / ``a_max`` on linear axes and ``omega_max`` / ``alpha_max`` on angular ones.
A kind's defaults may also give the box as ``lower`` / ``upper`` sequences and the axis limits
as one value per task axis; :func:`kind_defaults` turns them into those keys (per-axis values
must agree within the linear and within the angular axes).
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from pkmpipe.exceptions import ConfigError
from pkmpipe.machine.base import Machine

#: The paper's machine.
DEFAULT_KIND = "biglide"

#: ``kind -> (module, class, defaults)``.
_KINDS: dict[str, tuple[str, str, str]] = {
    "biglide": ("pkmpipe.machine.biglide", "Biglide", "BIGLIDE_DEFAULTS"),
    "five_bar": ("pkmpipe.machine.five_bar", "FiveBar", "FIVE_BAR_DEFAULTS"),
    "stewart": ("pkmpipe.machine.stewart", "Stewart", "STEWART_DEFAULTS"),
}


def kinds() -> tuple[str, ...]:
    """Every ``machine.kind`` allowed."""
    return tuple(_KINDS)


def _entry(kind: str) -> tuple[str, str, str]:
    try:
        return _KINDS[kind]
    except (KeyError, TypeError):
        raise ConfigError(
            f"machine.kind = {kind!r} is not allowed; allowed: {', '.join(_KINDS)}"
        ) from None


def machine_class(kind: str) -> type[Machine]:
    """The :class:`Machine` subclass of ``kind`` (:class:`ConfigError` for an unknown kind)."""
    module, name, _ = _entry(kind)
    cls: type[Machine] = getattr(importlib.import_module(module), name)
    return cls


def kind_defaults(kind: str) -> Mapping[str, Mapping[str, Any]]:
    """``section -> {key: value}``: the defaults ``kind`` gives the other sections (and any
    ``machine.*`` defaults beyond its class's), in configuration keys."""
    module, _, defaults = _entry(kind)
    table: Mapping[str, Mapping[str, Any]] = getattr(importlib.import_module(module), defaults)
    return _configuration_keys(machine_class(kind), table)


def _configuration_keys(
    cls: type[Machine], table: Mapping[str, Mapping[str, Any]]
) -> dict[str, dict[str, Any]]:
    out = {section: dict(values) for section, values in table.items()}
    out.get("machine", {}).pop("kind", None)
    ws = out.get("workspace", {})
    if "lower" in ws or "upper" in ws:
        lower, upper = ws.pop("lower"), ws.pop("upper")
        for name, lo, hi in zip(cls.task_names, lower, upper, strict=True):
            ws[f"{name}_min"], ws[f"{name}_max"] = lo, hi
    angular = [u == "rad" for u in cls.task_units]
    lim = out.get("limits", {})
    for linear_key, angular_key in (("v_max", "omega_max"), ("a_max", "alpha_max")):
        value = lim.get(linear_key)
        if not isinstance(value, list | tuple):
            continue
        groups = {
            linear_key: [v for v, a in zip(value, angular, strict=True) if not a],
            angular_key: [v for v, a in zip(value, angular, strict=True) if a],
        }
        del lim[linear_key]
        for key, values in groups.items():
            if values and any(v != values[0] for v in values):
                raise ConfigError(
                    f"{cls.kind} defaults: limits.{linear_key} = {list(value)} differ within "
                    f"the {'angular' if key == angular_key else 'linear'} axes"
                )
            if values:
                lim[key] = values[0]
    return out
