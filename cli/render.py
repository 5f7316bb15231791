"""Rich rendering of planner results: the Table II history and the solve summary."""

from __future__ import annotations

from rich.table import Table

from pkmpipe.result import PlanResult, Status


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
