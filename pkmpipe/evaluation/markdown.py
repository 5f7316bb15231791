"""``report.md``: the evaluation report rendered from its typed sections alone
(:class:`~pkmpipe.evaluation.sections.EvaluationReport`, as read back from ``metrics.json``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from pkmpipe.evaluation.online import OnlineEvaluation
from pkmpipe.evaluation.sections import EvaluationReport, Outcome
from pkmpipe.evaluation.tables import (
    NOT_RUN,
    TextTable,
    anchors_table,
    case_name,
    history_table,
    rms_table,
    speed_table,
    table2,
)
from pkmpipe.formatting import number as _f
from pkmpipe.formatting import sci as _e
from pkmpipe.formatting import speed_unit_text, unit_text
from pkmpipe.records import Skipped

__all__ = ["render_markdown", "render_online"]


def table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A Markdown table, and the blank line after it."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return [*lines, ""]


def _markdown(t: TextTable) -> list[str]:
    """The Markdown lines of a section's table (:mod:`pkmpipe.evaluation.tables`)."""
    return table(t.header, t.rows)


def pose(p: Sequence[float], spec: str = "g") -> str:
    """``(a, b, …)`` of the coordinates ``p``."""
    return "(" + ", ".join(format(float(c), spec) for c in p) + ")"


def case_line(c: Outcome) -> str:
    """One ALD solve in a sentence, or why the case was not run."""
    if isinstance(c, Skipped):
        return f"{NOT_RUN}: {c.skipped}"
    return (
        f"status **{c.status}**, travel time {_f(c.travel_time)} s, cost "
        f"{_f(c.cost)}, energy term {_f(c.energy)} s, {c.n_outer} outer / "
        f"{c.n_inner} inner iterations, {_f(c.cpu_seconds, '.3g')} CPU s, worst "
        f"violation {_e(c.max_violation)}, active: "
        + (", ".join(f"{k} ({n})" for k, n in c.active.items()) or "none")
    )


def render_markdown(r: EvaluationReport) -> str:
    """``report.md`` of the report ``r``."""
    L: list[str] = ["# pkmpipe evaluation report", ""]
    L += _header(r)
    L += _ald_cases(r)
    L += _learning(r)
    L += _closed_loop(r)
    L += _conditioning(r)
    L += _speed(r)
    L += _online(r)
    L += _robustness(r)
    return "\n".join(L)


def _figure(r: EvaluationReport, name: str) -> list[str]:
    cap = r.figures.get(name)
    return [f"![{cap}]({name})", "", f"*{cap}*", ""] if cap else []


def _header(r: EvaluationReport) -> list[str]:
    mach, ds = r.machine, r.dataset
    L = [
        f"Configuration hash `{r.config_hash}`; N = {r.N} samples per trajectory; data set "
        f"of {ds.n_trajectories} trajectories (status: "
        + ", ".join(f"{k} {v}" for k, v in sorted(ds.status.items()))
        + f"; splits: train {ds.splits['train']}, test {ds.splits['test']}, check "
        f"{ds.splits['check']}); machine.kind = {mach.kind} (task coordinates "
        f"{', '.join(mach.task_names)}; actuators {', '.join(mach.actuator_names)}). "
        "Every number below is in `metrics.json`; wall-clock "
        "figures vary from run to run. Non-converged ALD solves are data (their status is "
        f"shown); this run had {r.convergence_warnings} convergence warning(s).",
        "",
        "## Paper anchors (SPEC §8) beside ours",
        "",
    ]
    return L + _markdown(anchors_table(r))


def _ald_cases(r: EvaluationReport) -> list[str]:
    mach = r.machine
    name = case_name(r)
    tu = unit_text(mach.task_units)
    cases = mach.cases
    L = [
        f"## Table II analogue: the {name} with N samples",
        "",
        f"{name.capitalize()}: start {pose(cases.start)} {tu}, goal {pose(cases.goal)} {tu}, "
        "at rest" + ("" if mach.is_paper else f" ({cases.source})") + ". Energy = the "
        "normalized electric energy term ∫ Σ (tau_i / tau_max,i)² dt (s). Precision: worst "
        "final-state residual (equalities) and worst scaled violation of the inequalities "
        "of the returned solution.",
        "",
    ]
    L += _markdown(table2(r))
    pc = r.paper_case.outcome
    history = history_table(pc)
    if history is not None:
        L += [f"Convergence per outer iteration, N = {r.N} (the paper's Table II rows):", ""]
        L += _markdown(history)
    L += [
        f"## Fig. 6–7: the {name}",
        "",
        f"{name.capitalize()} at N = " + str(r.N) + ": " + case_line(pc),
        "",
    ]
    L += _figure(r, "fig06_07_paper_case.png") + _figure(r, "fig06_paths_table2.png")
    for fig in ("fig06_path_3d.png", "fig06_forces.png", "fig06_periods.png"):
        L += _figure(r, fig)

    te = r.time_energy
    L += [
        "## Fig. 8: time–energy vs energy-only",
        "",
        "Energy-only: w_t = 0 and the periods frozen, equal, at T_max / N.",
        "",
        "- time–energy: " + case_line(te.time_energy),
        "- energy-only: " + case_line(te.energy_only),
        "",
    ]
    if te.percent_faster is not None:
        L += [
            f"Time–energy planning is **{_f(te.percent_faster, '.1f')}% faster** "
            f"(paper: {_f(te.paper_percent, '.0f')}%; an independent IPOPT solve of this "
            f"specification: {_f(te.ipopt_percent)}%), for an electric energy change of "
            f"{_f(te.energy_change_percent, '.1f')}%.",
            "",
        ]
    L += _figure(r, "fig08_time_energy.png")

    ps = r.passages
    L += [
        "## Fig. 9: imposed passages",
        "",
        "Passages "
        + (", ".join(pose(p) for p in ps.passages) or "none")
        + f" {tu}, tolerance tol_pass = {_f(ps.tol_pass)} {tu}"
        + (f", at samples {list(ps.passage_indices)}" if ps.passage_indices is not None else "")
        + ".",
        "",
        "- " + case_line(ps.outcome),
    ]
    if ps.passage_errors is not None:
        L += [
            f"- passage errors ({tu}): {', '.join(_e(e) for e in ps.passage_errors)}; worst "
            f"{_e(ps.max_passage_error)} (paper: {_e(ps.paper_precision)} with 7 primal "
            f"× 9 dual iterations)"
        ]
    L += ["", *_figure(r, "fig09_passages.png")]

    ms = r.mass_sensitivity
    L += [
        "## Fig. 10: sensitivity to the EE mass",
        "",
        f"- m_ee = {_f(ms.m_ee[0])} kg: " + case_line(ms.base),
        f"- m_ee = {_f(ms.m_ee[1])} kg: " + case_line(ms.heavy),
        "",
    ]
    if ms.travel_time_change_percent is not None:
        L += [
            f"The heavier EE changes the travel time by "
            f"{_f(ms.travel_time_change_percent, '+.2f')}% and the electric energy term by "
            f"{_f(ms.energy_change_percent, '+.2f')}%.",
            "",
        ]
    return L + _figure(r, "fig10_mass.png")


def _learning(r: EvaluationReport) -> list[str]:
    mach = r.machine
    task = list(mach.task_names)
    rates = [f"{n}d" for n in task]
    goals = [f"{n}T" for n in task]
    offsets = [f"{n}T-{n}" for n in task]
    L = [
        "## NeFuMOP: the two planner variants",
        "",
        f"`state` is the paper's planner (inputs {', '.join([*task, *rates])}); `state+goal` "
        f"also sees the goal ({', '.join(goals)}), its premises in the machine's frame "
        f"({', '.join(offsets)}) unless "
        "`train.goal_frame = absolute` (features column). `DIR/model` holds the variant of "
        "`train.inputs`; the other one comes "
        "from `DIR/model-goal` (`DIR/model-state`) if present, else the evaluate stage trains "
        "it with the same settings into `report/variant-goal/` (`variant-state/`) by the "
        "ordinary cluster and train stages (source column).",
        "",
    ]
    L += table(
        [
            "variant",
            "inputs",
            "features",
            "rules",
            "consequent",
            "epochs (kept)",
            "training rows",
            "training s",
            "source",
        ],
        [
            [
                k,
                ", ".join(v.inputs),
                ", ".join(v.features),
                str(v.n_rules),
                v.consequent,
                f"{v.n_epochs} ({v.best_epoch})",
                str(v.training_rows),
                _f(v.training_seconds, ".3g"),
                v.source,
            ]
            for k, v in r.models.items()
        ],
    )
    L += ["## Fig. 11–12: membership functions, RMS per epoch", ""]
    for name in r.figures:
        if name.startswith("fig11_"):
            L += _figure(r, name)
    L += _figure(r, "fig12_training.png")

    outputs, unit_of = mach.outputs, mach.units
    L += [
        "## Tables III–IV: RMS error per split",
        "",
        "Normalized: errors divided by the training split's output ranges (the paper's RMS; "
        f"`all` over {', '.join(outputs)}); physical: "
        + ", ".join(unit_of.get(o, "") for o in outputs)
        + ". Perturbed: "
        + r.perturbation.rule
        + f"; fraction {_f(r.perturbation.fraction)}, seed "
        f"{r.perturbation.seed}.",
        "",
    ]
    L += _markdown(rms_table(r))
    L += [
        "Paper: training 0.0154, testing 0.0019 (Table III); perturbed testing 0.0024, "
        "checking 0.0026 (Table IV).",
        "",
    ]
    return L + _circle(r)


def _circle(r: EvaluationReport) -> list[str]:
    mach, ci = r.machine, r.circle
    tu = unit_text(mach.task_units)
    circ = mach.cases.circle
    what = (
        "no circle case"
        if circ is None
        else f"Circle of radius {_f(circ.radius)} {tu} about {pose(circ.centre[:2])} {tu}, "
        f"from rest at {pose([circ.centre[0] + circ.radius, *circ.centre[1:2]])} "
        f"{tu} back to rest there, passages at every interior sample"
    )
    L = [
        "## Fig. 13: generalization to a circle",
        "",
        what
        + ". ALD: "
        + case_line(ci.ald)
        + (
            f"; worst passage error {_e(ci.max_passage_error)} {tu}"
            if ci.max_passage_error is not None
            else ""
        )
        + ".",
        "",
        "NeFuMOP queried along the ALD states (goal = the circle's start for the "
        "goal-conditioned variant); energy by the left-point rule Σ h_k e(tau_k) on both "
        "sides (the planner gives the force at the start of each period only).",
        "",
    ]
    acts = mach.actuator_names
    au = unit_text(mach.actuator_units)
    unit_of = mach.units
    rows = [
        [
            k,
            *(_f(v.rms_tau[a]) for a in acts),
            _f(v.rms_h),
            _f(v.max_abs_tau),
            _f(v.travel_time_ald),
            _f(v.travel_time_nefumop),
            _f(v.energy_ald),
            _f(v.energy_nefumop),
            _f(v.energy_difference_percent, "+.1f"),
        ]
        for k, v in ci.predictions.items()
    ]
    if rows:
        L += table(
            [
                "variant",
                *(f"RMS {a} ({unit_of.get(a, '')})" for a in acts),
                "RMS h (s)",
                f"max abs Δtau ({au})",
                "ALD time (s)",
                "NeFuMOP time (s)",
                "ALD energy (s)",
                "NeFuMOP energy (s)",
                "energy diff. (%)",
            ],
            rows,
        )
    return L + _figure(r, "fig13_circle.png")


def _closed_loop(r: EvaluationReport) -> list[str]:
    cl = r.closed_loop
    tu = unit_text(r.machine.task_units)
    L = [
        "## Online planning in closed loop (beyond the paper)",
        "",
        f"Rule: {cl.rule}. {cl.n_pairs} testing pairs with a converged ALD optimum "
        f"({cl.n_excluded_not_converged} testing pairs left out: ALD did not converge). "
        "Worst violation: scaled, of the OCP's inequalities (forces at both ends of each "
        "period, velocity, workspace, conditioning, travel time); ALD's includes its final "
        "state, which it imposes (SPEC §5). Cost ratio: closed-loop cost / ALD cost for the "
        "same pair.",
        "",
    ]
    o = cl.optima
    rows = [
        [
            "ALD optimum",
            "imposed",
            "imposed",
            _f(o.travel_time.median),
            _f(o.cost.median),
            "1",
            _e(o.max_violation.max),
            "–",
        ]
    ]
    for k, v in cl.variants.items():
        rows.append(
            [
                k,
                _e(v.final_position_error.median),
                _e(v.final_position_error.max),
                _f(v.travel_time.median),
                _f(v.cost.median),
                _f(v.cost_ratio.median),
                _e(v.max_violation.max),
                f"{v.n_diverged} / {v.n_within_1cm}",
            ]
        )
    L += table(
        [
            "planner",
            f"final error median ({tu})",
            f"final error max ({tu})",
            "travel time median (s)",
            "cost median",
            "cost ratio median",
            "worst violation max",
            "diverged / within 1 cm",
        ],
        rows,
    )
    variants = list(cl.variants)
    rows = []
    for p in cl.pairs:
        row = [
            str(p.traj_id),
            f"{pose(p.start, '.3f')} → {pose(p.goal, '.3f')}",
            _f(p.ald.travel_time),
            _f(p.ald.cost),
        ]
        for k in variants:
            ro = p.rollouts.get(k)
            row += (
                [_e(ro.final_position_error), _f(ro.travel_time), _f(ro.cost), _e(ro.max_violation)]
                if ro is not None
                else ["–"] * 4
            )
        rows.append(row)
    hdr = ["traj", f"pair ({tu})", "ALD time (s)", "ALD cost"]
    for k in variants:
        hdr += [f"{k}: error ({tu})", f"{k}: time (s)", f"{k}: cost", f"{k}: violation"]
    L += ["Every testing pair, both variants side by side:", "", *table(hdr, rows)]
    return L + _figure(r, "fig14_closed_loop.png")


def _conditioning(r: EvaluationReport) -> list[str]:
    co = r.conditioning
    if co is None:
        return []
    L = [
        "## Conditioning: the kappa map and the moves it shapes",
        "",
        f"Conditioning limit kappa_max = {_f(co.kappa_max)} ({co.rule}). Data set: "
        f"the constraint is active on **{co.n_active} of {co.n_converged}** "
        f"converged moves ({_f(100 * co.active_share, '.1f')}%); largest kappa "
        f"{_f(co.kappa_max_seen)}.",
    ]
    if co.box_share_excluded is not None:
        L += [
            f"The limit (and any pocket of the other assembly mode) excludes "
            f"{_f(100 * co.box_share_excluded, '.1f')}% of the box; the straight lines "
            f"of {co.straight_line_cut_n} of the data set's moves "
            f"({_f(100 * _nan(co.straight_line_cut_share), '.1f')}%) leave the admissible "
            f"region, {co.straight_line_cut_converged} of them planned to convergence "
            "around it."
        ]
    ref = co.reference
    if ref is not None:
        L += [
            "",
            f"{case_name(r).capitalize()}: its straight line peaks at kappa "
            f"{_f(ref.straight_line_max_kappa)} (the initial guess's samples at "
            f"{_f(ref.initial_max_kappa)}); ALD's optimum ({ref.status}) stays at "
            f"kappa <= {_f(ref.optimum_max_kappa)}, worst scaled conditioning "
            f"violation {_e(ref.optimum_conditioning_violation)}, "
            f"{ref.active} conditioning row(s) active.",
        ]
    return [*L, "", *_figure(r, "fig17_kappa_map.png")]


def _nan(v: float | None) -> float:
    return math.nan if v is None else v


def _speed(r: EvaluationReport) -> list[str]:
    sp = r.speed
    L = [
        "## Speed",
        "",
        f"One ALD solve of the {case_name(r)}: "
        f"{_f(sp.ald_solve_wall_seconds, '.3g')} s wall, "
        f"{_f(sp.ald_solve_cpu_seconds, '.3g')} CPU s (paper: 111–122 CPU s); data set "
        f"median {_f(sp.dataset_solve_seconds_median, '.3g')} s per trajectory (batched).",
        "",
    ]
    L += _markdown(speed_table(r))
    return [
        *L,
        "An online trajectory is N queries plus N forward-dynamics steps (the closed "
        "loop without scoring).",
        "",
    ]


def _online(r: EvaluationReport) -> list[str]:
    on = r.online
    L = [
        "## Multi-stage online planning (SPEC §10, beyond the paper)",
        "",
        "Propose a whole move with a learned model, repair it without optimizing (speeds "
        "clamped, distance fitted by time scaling, periods stretched where a force exceeds "
        "its limit), project it exactly onto the goal at rest, verify it with the code that "
        "scores an ALD solution, and refine with ALD (warm-started) only where verification "
        "fails.",
        "",
    ]
    if not isinstance(on, OnlineEvaluation):
        return [*L, f"Not run: {on.skipped if on is not None else 'no online metrics'}.", ""]
    return L + render_online(on, r.machine.task_units) + _figure(r, "fig15_online.png")


def _robustness(r: EvaluationReport) -> list[str]:
    rb = r.robustness
    if rb is None:
        return []
    L = ["## Robustness: execution on an imperfect machine (SPEC §11, beyond the paper)", ""]
    if isinstance(rb, Skipped):
        return [*L, f"Not run: {rb.skipped}.", ""]
    return [*L, *rb.markdown(), *_figure(r, "fig16_robustness.png")]


def render_online(d: OnlineEvaluation, task_units: Sequence[str] = ("m",)) -> list[str]:
    """Markdown lines of the multi-stage online planner's evaluation (positions in
    ``task_units``)."""
    tu = unit_text(task_units)
    speed = speed_unit_text(task_units)
    L = [
        f"{d.n_moves} moves ({d.source}; ALD converged on {d.n_reference}, the "
        "reference of the cost ratios), proposal models trained on "
        f"{d.n_training_moves} moves; the planner proposes with "
        f"{', '.join(d.selected)} (selected on the checking split). Feasible: every "
        "constraint within 1e-6 (scaled) and the goal at rest within 1e-9, without ALD. Cost "
        "ratio: to the ALD optimum of the same move, over the feasible moves. Seconds per plan: "
        "one move per call (median), and one call for all moves.",
        "",
    ]
    ald1, aldb = d.ald_seconds_single, d.ald_seconds_batch
    rows = []
    for p in d.planners:
        cr = p.cost_ratio
        rows.append(
            [
                p.name + (f" ({p.note})" if p.note else ""),
                f"{100 * p.feasible_share:.1f}%",
                _f(cr["median"], ".5f"),
                _f(cr["p95"], ".5f"),
                _f(cr["max"], ".4f"),
                _f(p.final_position_error["max"], ".1e"),
                _f(p.final_speed["max"], ".1e"),
                _f(p.worst_violation["max"], ".1e"),
                _f(1e3 * p.seconds_single, ".3g"),
                _f(1e6 * p.seconds_batch, ".3g"),
                _f(ald1 / p.seconds_single, ".3g"),
                _f(aldb / p.seconds_batch, ".3g"),
            ]
        )
    L += table(
        [
            "planner",
            "feasible (no ALD)",
            "cost ratio median",
            "p95",
            "max",
            f"final error max ({tu})",
            f"final speed max ({speed})",
            "worst violation max",
            "one call (ms)",
            "batch (µs/plan)",
            "× one ALD solve",
            "× batched ALD",
        ],
        rows,
    )
    L += [
        f"ALD in the same run: {_f(ald1, '.3g')} s for one solve, {_f(1e3 * aldb, '.3g')} ms "
        "per move batched. Targets of the learned stage: feasible ≥ 98%, cost ratio ≤ 1.003 "
        "(median), ≤ 1.01 (p95), ≤ 1.03 (max), ≤ 0.5 ms per plan in one call, ≥ 20 000 plans/s "
        "in a batch and ≥ 100× faster than batched ALD.",
        "",
    ]
    w = d.warm
    if w:
        L += [
            "ALD warm-started from the planner's learned plans against its cold start (SPEC §5 "
            "initial guess), same moves:",
            "",
            "| | cold | warm | ratio |",
            "|---|---|---|---|",
            f"| inner iterations (median) | {_f(w.inner_cold)} | {_f(w.inner_warm)} | "
            f"{_f(w.inner_ratio, '.3g')}× fewer |",
            f"| outer iterations (median) | {_f(w.outer_cold)} | {_f(w.outer_warm)} | |",
            f"| wall s per move solved alone (median of {w.n_single}) | "
            f"{_f(w.single_cold, '.3g')} | {_f(w.single_warm, '.3g')} | "
            f"{_f(w.time_ratio, '.3g')}× less |",
            f"| CPU s per move, ALD's accounting (median) | {_f(w.cpu_cold, '.3g')} | "
            f"{_f(w.cpu_warm, '.3g')} | {_f(w.cpu_ratio, '.3g')}× |",
            f"| wall s, one batched solve of all | {_f(w.wall_cold, '.3g')} | "
            f"{_f(w.wall_warm, '.3g')} | {_f(w.batch_time_ratio, '.3g')}× (a batch "
            "waits for its slowest move) |",
            f"| converged | {w.converged_cold} / {w.n} | {w.converged_warm} / {w.n} | |",
            "",
            f"Relative cost gap (warm - cold) / cold: median {_f(w.cost_gap_median, '.1e')}, "
            f"largest {_f(w.cost_gap_abs_max, '.1e')}; same optimum (|gap| ≤ 1e-6) on "
            f"{_f(100 * w.share_same_optimum, '.0f')}% "
            "of the moves where both converged (SPEC §4: near-equal local optima differ by "
            "up to about 1e-3).",
            "",
        ]
    return L
