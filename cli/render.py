"""Rich rendering of planner results: the Table II history and the solve summary."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from rich.table import Table

from pkmpipe.formatting import speed_unit_text, unit_text
from pkmpipe.result import PlanResult, Status

if TYPE_CHECKING:
    from pkmpipe.online.planner import MovePlan


def history_table(
    result: PlanResult, title: str = "ALD convergence (paper Table II columns)"
) -> Table:
    table = Table(title=title)
    for col in (
        "outer",
        "inner",
        "CPU s",
        "travel time (s)",
        "energy",
        "cost",
        "eq. precision",
        "ineq. precision",
        "KKT",
        "mu",
    ):
        table.add_column(col, justify="right")
    for r in result.history:
        table.add_row(
            str(r.outer),
            str(r.inner_iterations),
            f"{r.cpu_seconds:.3f}",
            f"{r.travel_time:.4f}",
            f"{r.energy:.5f}",
            f"{r.cost:.6f}",
            f"{r.eq_precision:.1e}",
            f"{r.ineq_precision:.1e}",
            f"{r.kkt:.1e}",
            f"{r.mu:.0e}",
        )
    return table


def summary_table(result: PlanResult, title: str = "Solution") -> Table:
    style = "green" if result.status is Status.CONVERGED else "bold red"
    table = Table(title=title, show_header=False)
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("status", f"[{style}]{result.status.value}[/] ({result.message})")
    table.add_row("cost E", f"{result.cost:.6f}")
    table.add_row("  electric energy term", f"{result.cost_energy:.6f}")
    table.add_row("  kinetic energy term", f"{result.cost_kinetic:.6f}")
    table.add_row("  travel time term", f"{result.cost_time:.6f}")
    table.add_row("travel time (s)", f"{result.travel_time:.4f}")
    table.add_row("KKT residual", f"{result.kkt_residual:.2e}")
    table.add_row("iterations (outer / inner)", f"{result.n_outer} / {result.n_inner}")
    table.add_row("CPU seconds", f"{result.cpu_seconds:.3f}")
    for kind, viol in result.violations.items():
        mark = "" if viol <= 1e-6 else " [red]violated[/]"
        table.add_row(f"worst violation: {kind}", f"{viol:.1e}{mark}")
    active = ", ".join(f"{k} ({n})" for k, n in result.active.items() if n) or "none"
    table.add_row("active constraints", active)
    if result.passage_errors.size:
        table.add_row("passage errors (m)", ", ".join(f"{e:.1e}" for e in result.passage_errors))
    return table


def _status(p: MovePlan) -> str:
    return f"[{'green' if p.success else 'bold red'}]{p.status.value}[/]"


def pose_text(x: Sequence[float]) -> str:
    """A pose in the task coordinates, every coordinate: ``(0.1000, -0.2000)``."""
    return "(" + ", ".join(f"{float(c):.4f}" for c in x) + ")"


def move_table(
    p: MovePlan, units: Sequence[str] = ("m", "m"), title: str = "Online plan (SPEC §10)"
) -> Table:
    """One move of the multi-stage planner: stage, status, verification figures, latency
    (``units``: the machine's task units, e.g. ``("m", "m")``)."""
    u = unit_text(units)
    table = Table(title=title, show_header=False)
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("move", f"{pose_text(p.start)} → {pose_text(p.goal)} {u}, rest to rest")
    table.add_row("stage", p.stage)
    table.add_row("status", f"{_status(p)} ({p.message})")
    if p.model:
        table.add_row("proposal model", p.model)
    table.add_row("cost E", f"{p.cost:.6f}")
    table.add_row(
        "  electric / kinetic / time terms",
        f"{p.cost_energy:.6f} / {p.cost_kinetic:.6f} / {p.cost_time:.6f}",
    )
    table.add_row("travel time (s)", f"{p.travel_time:.4f}")
    table.add_row("worst scaled violation", f"{p.worst_violation:.1e}")
    table.add_row(f"final position error ({u})", f"{p.final_position_error:.1e}")
    table.add_row(f"final speed ({speed_unit_text(units)})", f"{p.final_speed:.1e}")
    if p.stage != "ald":
        table.add_row("learned stage (ms per move)", f"{1e3 * p.learned_seconds:.3f}")
    if p.stage == "refined":
        table.add_row(
            "learned plan: cost, verified",
            f"{p.learned_cost:.6f}, {'yes' if p.learned_feasible else 'no'}",
        )
    if p.stage != "learned":
        table.add_row(
            "ALD iterations (outer / inner), CPU s",
            f"{p.n_outer} / {p.n_inner}, {p.refine_seconds:.3f}",
        )
    for kind, viol in p.violations.items():
        mark = "" if viol <= 1e-6 else " [red]violated[/]"
        table.add_row(f"worst violation: {kind}", f"{viol:.1e}{mark}")
    active = ", ".join(f"{k} ({n})" for k, n in p.active.items() if n) or "none"
    table.add_row("active constraints", active)
    return table


def moves_table(
    plans: Sequence[MovePlan], units: Sequence[str] = ("m", "m"), limit: int = 30
) -> Table:
    """Many moves: one row each (the first ``limit``), and the totals in the caption."""
    table = Table(title=f"{len(plans)} moves")
    for col in (
        "move",
        "stage",
        "status",
        "model",
        "cost",
        "travel time (s)",
        "worst violation",
        f"final error ({unit_text(units)})",
        "learned (ms)",
        "ALD inner",
    ):
        table.add_column(col, justify="right")
    for i, p in enumerate(plans[:limit]):
        table.add_row(
            str(i),
            p.stage,
            _status(p),
            p.model or "–",
            f"{p.cost:.5f}",
            f"{p.travel_time:.3f}",
            f"{p.worst_violation:.1e}",
            f"{p.final_position_error:.1e}",
            "–" if p.stage == "ald" else f"{1e3 * p.learned_seconds:.3f}",
            str(p.n_inner) if p.stage != "learned" else "–",
        )
    stages: dict[str, int] = {}
    for p in plans:
        stages[p.stage] = stages.get(p.stage, 0) + 1
    ok = sum(p.success for p in plans)
    table.caption = (
        f"{ok} of {len(plans)} verified or converged; stages: "
        + ", ".join(f"{k} {v}" for k, v in stages.items())
        + (f"; first {limit} shown" if len(plans) > limit else "")
    )
    return table
