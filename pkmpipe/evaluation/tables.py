"""The evaluation report's tables as text: one function per section, giving its column titles
and formatted rows, which ``report.md`` (:mod:`pkmpipe.evaluation.markdown`) and the console
tables of ``pkm evaluate`` both show."""

from __future__ import annotations

from typing import Protocol

from pkmpipe.evaluation.sections import EvaluationReport, Outcome
from pkmpipe.formatting import MISSING, TextTable, unit_text
from pkmpipe.formatting import number as _f
from pkmpipe.formatting import sci as _e
from pkmpipe.records import Skipped

__all__ = [
    "NOT_RUN",
    "RMS_SPLITS",
    "TextTable",
    "anchors_table",
    "case_name",
    "cases_table",
    "history_table",
    "rms_table",
    "speed_table",
    "table2",
]

#: The splits of the RMS tables (Tables III–IV), in the order shown.
RMS_SPLITS = ("train", "test", "check", "test_perturbed", "check_perturbed")

#: How a status cell of a case the configuration does not admit begins (``not run: why``).
NOT_RUN = "not run"


_table = TextTable.of


def case_name(r: EvaluationReport) -> str:
    """What the report calls its reference move: ``paper case`` on the paper's machine."""
    return "paper case" if r.machine.is_paper else "reference move"


def anchors_table(r: EvaluationReport) -> TextTable:
    """The paper's figures (SPEC §8) beside ours."""
    return _table(["what", "paper", "ours"], [[a.what, a.paper, _f(a.ours)] for a in r.anchors])


class _SolveFigures(Protocol):
    """What an ALD solve and one of its outer iterations both report."""

    @property
    def cpu_seconds(self) -> float: ...
    @property
    def travel_time(self) -> float: ...
    @property
    def energy(self) -> float: ...
    @property
    def eq_precision(self) -> float: ...
    @property
    def ineq_precision(self) -> float: ...


#: The columns of :func:`_solve_cells`.
_SOLVE_COLUMNS = ("CPU s", "travel time (s)", "energy (s)", "eq. precision", "ineq. precision")


def _solve_cells(s: _SolveFigures) -> list[str]:
    return [
        _f(s.cpu_seconds, ".3g"),
        _f(s.travel_time),
        _f(s.energy),
        _e(s.eq_precision),
        _e(s.ineq_precision),
    ]


def table2(r: EvaluationReport) -> TextTable:
    """Table II analogue: the reference move with each N; a case not run shows
    ``not run: why`` as its status."""
    header = ["N", "status", "outer", "inner", *_SOLVE_COLUMNS]
    rows = []
    for row in r.table2:
        c = row.outcome
        if isinstance(c, Skipped):
            rows.append([str(row.N), f"{NOT_RUN}: {c.skipped}"] + [MISSING] * (len(header) - 2))
        else:
            rows.append([str(row.N), c.status, str(c.n_outer), str(c.n_inner), *_solve_cells(c)])
    return _table(header, rows)


def history_table(c: Outcome) -> TextTable | None:
    """The paper's Table II rows: one ALD solve per outer iteration; ``None`` if not run."""
    if isinstance(c, Skipped):
        return None
    return _table(
        ["outer", "inner", *_SOLVE_COLUMNS, "mu"],
        [
            [str(h.outer), str(h.inner_iterations), *_solve_cells(h), _f(h.mu, ".0e")]
            for h in c.history
        ],
    )


def cases_table(r: EvaluationReport) -> TextTable:
    """The ALD cases of Figs. 6-10 and 13, a note on each; a case not run shows
    ``not run: why`` as its status."""
    te, ps, ms = r.time_energy, r.passages, r.mass_sensitivity
    tu = unit_text(r.machine.task_units)
    cases: list[tuple[str, Outcome, str]] = [
        (f"{case_name(r)} (Fig. 6-7)", r.paper_case.outcome, ""),
        (
            "energy only (Fig. 8)",
            te.energy_only,
            f"time-energy {_f(te.percent_faster, '.1f')}% faster (paper 21%)",
        ),
        (
            "passages (Fig. 9)",
            ps.outcome,
            f"worst passage error {_f(ps.max_passage_error, '.1e')} {tu} (paper 7e-4)",
        ),
        (
            f"m_ee = {_f(ms.m_ee[1])} kg (Fig. 10)",
            ms.heavy,
            f"travel time {_f(ms.travel_time_change_percent, '+.2f')}%",
        ),
        ("circle (Fig. 13)", r.circle.ald, ""),
    ]
    rows = []
    for name, c, note in cases:
        if isinstance(c, Skipped):
            rows.append([name, f"{NOT_RUN}: {c.skipped}", *[MISSING] * 4, "see below"])
            continue
        rows.append(
            [
                name,
                c.status,
                _f(c.travel_time),
                _f(c.cost),
                _f(c.energy),
                _f(c.cpu_seconds, ".3g"),
                note,
            ]
        )
    header = ["case", "status", "travel time (s)", "cost", "energy (s)", "CPU s", "note"]
    return _table(header, rows)


def rms_table(r: EvaluationReport, normalized_outputs: bool = True) -> TextTable:
    """Tables III–IV analogue: RMS error per variant and split, normalized (all outputs, and
    each one unless ``normalized_outputs`` is false) and per output in its units."""
    outputs, unit_of = r.machine.outputs, r.machine.units
    per_output = outputs if normalized_outputs else ()
    header = [
        "variant",
        "split",
        "rows",
        "all (norm.)",
        *(f"{o} (norm.)" for o in per_output),
        *(f"{o} ({unit_of.get(o, '')})" for o in outputs),
    ]
    rows = [
        [
            variant,
            split,
            str(entry[split].n),
            _f(entry[split].normalized["all"]),
            *(_f(entry[split].normalized[o]) for o in per_output),
            *(_f(entry[split].physical[o]) for o in outputs),
        ]
        for variant, entry in r.rms.items()
        for split in RMS_SPLITS
    ]
    return _table(header, rows)


def speed_table(r: EvaluationReport) -> TextTable:
    """Each variant's query and online-trajectory time, their speedups over one ALD solve,
    and its training time."""
    return _table(
        [
            "variant",
            "one query (µs)",
            "speedup vs one ALD solve",
            "online trajectory (ms)",
            "speedup (trajectory)",
            "training s (paper 283 s)",
        ],
        [
            [
                k,
                _f(1e6 * v.query_seconds, ".3g"),
                _f(v.speedup_query_vs_ald, ".3g"),
                _f(1e3 * v.online_trajectory_seconds, ".3g"),
                _f(v.speedup_trajectory_vs_ald, ".3g"),
                _f(v.training_seconds, ".3g"),
            ]
            for k, v in r.speed.variants.items()
        ],
        short_header=[
            "variant",
            "query (µs)",
            "speedup",
            "trajectory (ms)",
            "speedup (trajectory)",
            "training s (paper 283)",
        ],
    )
