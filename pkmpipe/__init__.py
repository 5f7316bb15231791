"""pkmpipe: data-driven multi-stage motion planning of parallel kinematic machines."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

__all__ = ["OnlinePlanner", "__version__"]

if TYPE_CHECKING:
    from pkmpipe.fuzzy.planner import OnlinePlanner


def __getattr__(name: str) -> Any:
    # Lazy, so that `import pkmpipe` stays light (no torch, no pyarrow).
    if name == "OnlinePlanner":
        from pkmpipe.fuzzy.planner import OnlinePlanner

        return OnlinePlanner
    raise AttributeError(name)
