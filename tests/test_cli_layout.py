"""Console tables laid out to the console's width (``cli/layout.py``), the tables of
``pkm cluster`` and ``pkm train`` on a 6-DOF model, and the consoles' width where no terminal
gives one (``cli/common.py``)."""

from __future__ import annotations

import io
import os
import re
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from rich.console import Console
from rich.table import Table
from typer.testing import CliRunner

from cli import common
from cli.cluster import centers_table
from cli.layout import _blocks, fit
from cli.main import app
from cli.train import rms_table
from pkmpipe.fuzzy.stages import ClusterResult

#: The 6-DOF platform's premise dimensions (12 state inputs and the goal offset) and outputs.
STEWART_INPUTS = (
    *("x", "y", "z", "phi", "theta", "psi"),
    *("xd", "yd", "zd", "phid", "thetad", "psid"),
    *("xT-x", "yT-y", "zT-z", "phiT-phi", "thetaT-theta", "psiT-psi"),
)
STEWART_OUTPUTS = ("tau1", "tau2", "tau3", "tau4", "tau5", "tau6", "h")
STEWART_UNITS = {
    **dict.fromkeys(("x", "y", "z", "xT-x", "yT-y", "zT-z"), "m"),
    **dict.fromkeys(("phi", "theta", "psi", "phiT-phi", "thetaT-theta", "psiT-psi"), "rad"),
    **dict.fromkeys(("xd", "yd", "zd"), "m/s"),
    **dict.fromkeys(("phid", "thetad", "psid"), "rad/s"),
    **dict.fromkeys(STEWART_OUTPUTS[:6], "N"),
    "h": "s",
}
BIGLIDE_INPUTS = ("x", "y", "xd", "yd")
BIGLIDE_OUTPUTS = ("tau1", "tau2", "h")
BIGLIDE_UNITS = {"x": "m", "y": "m", "xd": "m/s", "yd": "m/s", "tau1": "N", "tau2": "N", "h": "s"}


def clusters(inputs: tuple[str, ...], outputs: tuple[str, ...], k: int, seed: int = 0):
    """A :class:`ClusterResult` of ``k`` rules whose columns span 1e-4 … 8e3 in magnitude."""
    rng = np.random.default_rng(seed)
    D = len(inputs) + len(outputs)
    scale = 10.0 ** rng.uniform(-4, 3.9, D)
    lo = -scale * rng.uniform(0.1, 1.0, D)
    return ClusterResult(
        directory=Path("run/clusters"),
        skipped=True,
        reasons=(),
        columns=(*inputs, *outputs),
        n_inputs=len(inputs),
        centers=rng.uniform(0, 1, (k, D)),
        sigmas=rng.uniform(0.05, 0.5, D),
        bounds=np.stack([lo, lo + 2 * scale]),
        potentials=np.sort(rng.uniform(1, 20, k))[::-1],
        n_rows=240,
        seconds=0.0,
        manifest={},
    )


def render(tables: list[Table], width: int) -> str:
    console = Console(width=width, record=True, file=io.StringIO())
    for t in tables:
        console.print(t)
    return console.export_text()


def laid_out(table: Table, width: int, keys: int = 1) -> str:
    return render(fit(Console(width=width, file=io.StringIO()), table, keys), width)


def cells(text: str) -> dict[tuple[str, str], str]:
    """``{(row label, column title): cell}`` of every table in ``text``, a rich rendering whose
    rows take one line each (headers may wrap: their lines are joined per column)."""
    out: dict[tuple[str, str], str] = {}
    header: list[list[str]] = []
    for line in text.splitlines():
        if line.startswith("┃"):
            header.append([c.strip() for c in line.strip("┃").split("┃")])
        elif line.startswith("│"):
            row = [c.strip() for c in line.strip("│").split("│")]
            titles = [" ".join(w for w in col if w) for col in zip(*header, strict=True)]
            for title, cell in zip(titles[1:], row[1:], strict=True):
                assert (row[0], title) not in out, (row[0], title)
                out[row[0], title] = cell
        elif line.startswith("└"):
            header = []
    return out


def centre_cells(c: ClusterResult, unit_of: dict[str, str]) -> dict[tuple[str, str], str]:
    """What the transposed centres table must show: each variable's name (unit) kind beside
    each rule's centre and its width, to four significant digits, and each rule's potential."""
    phys = c.bounds[0] + c.centers * (c.bounds[1] - c.bounds[0])
    widths = c.sigmas * (c.bounds[1] - c.bounds[0])
    want = {}
    for i, name in enumerate(c.columns):
        label = f"{name} ({unit_of[name]}) {'in' if i < c.n_inputs else 'out'}"
        for j in range(c.n_rules):
            want[label, str(j + 1)] = format(phys[j, i], ".4g")
        want[label, "sigma"] = format(widths[i], ".4g")
    for j in range(c.n_rules):
        want["potential", str(j + 1)] = format(c.potentials[j], ".4g")
    want["potential", "sigma"] = ""
    return want


def check_lines(text: str, width: int) -> None:
    assert max(len(line) for line in text.splitlines()) <= width
    assert "…" not in text  # rich's mark of a cut cell


@pytest.mark.parametrize("width", [80, 160])
def test_an_18_input_model_shows_every_variable_and_every_centre(width: int) -> None:
    c = clusters(STEWART_INPUTS, STEWART_OUTPUTS, k=21)
    text = laid_out(centers_table(c, STEWART_UNITS), width)
    check_lines(text, width)
    assert cells(text) == centre_cells(c, STEWART_UNITS)
    # transposed, in blocks numbered 1/n … n/n
    numbers = re.findall(r"cluster centres \(physical units\) \((\d+)/(\d+)\)", text)
    n = int(numbers[0][1])
    assert n > 1
    assert numbers == [(str(i), str(n)) for i in range(1, n + 1)]


def old_centers_table(c: ClusterResult, unit_of: dict[str, str]) -> Table:
    """The centres table as ``pkm cluster`` printed it before the layout of wide models."""
    table = Table(title=f"{c.n_rules} rules: cluster centres (physical units)")
    table.add_column("rule", justify="right")
    for i, name in enumerate(c.columns):
        kind = "in" if i < c.n_inputs else "out"
        table.add_column(f"{name} ({unit_of.get(name, '')}) {kind}", justify="right")
    table.add_column("potential", justify="right")
    phys = c.bounds[0] + c.centers * (c.bounds[1] - c.bounds[0])
    for j, row in enumerate(phys):
        table.add_row(str(j + 1), *(f"{v:.4g}" for v in row), f"{c.potentials[j]:.4g}")
    widths = c.sigmas * (c.bounds[1] - c.bounds[0])
    table.add_row("sigma", *(f"{v:.4g}" for v in widths), "", style="dim")
    return table


def test_the_paper_machines_table_is_unchanged_where_it_fits_and_whole_where_not() -> None:
    c = clusters(BIGLIDE_INPUTS, BIGLIDE_OUTPUTS, k=3, seed=1)
    wide = laid_out(centers_table(c, BIGLIDE_UNITS), 160)
    assert wide == render([old_centers_table(c, BIGLIDE_UNITS)], 160)
    assert len(wide.splitlines()) == 1 + 3 + 4 + 1  # title, header, rules and sigma, border
    narrow = laid_out(centers_table(c, BIGLIDE_UNITS), 60)
    check_lines(narrow, 60)
    assert cells(narrow) == centre_cells(c, BIGLIDE_UNITS)


def train_result(outputs: tuple[str, ...], units: dict[str, str], seed: int = 0):
    """What :func:`cli.train.rms_table` reads of a training result."""
    rng = np.random.default_rng(seed)

    def entry(n: int) -> dict:
        return {
            "n": n,
            "normalized": {"all": rng.uniform(0, 1), **{o: rng.uniform(0, 1) for o in outputs}},
            "physical": {o: rng.uniform(0, 1) * 10.0 ** rng.integers(-3, 4) for o in outputs},
        }

    planner = SimpleNamespace(output_names=outputs, units=units)
    metrics = {"train": entry(96), "test": entry(12), "check": entry(12)}
    return SimpleNamespace(planner=planner, metrics=metrics)


@pytest.mark.parametrize("width", [80, 160])
def test_the_rms_table_of_seven_outputs_shows_every_title_and_value(width: int) -> None:
    r = train_result(STEWART_OUTPUTS, STEWART_UNITS)
    text = laid_out(rms_table(r), width)  # type: ignore[arg-type]
    check_lines(text, width)
    want = {}
    for split in ("train", "test", "check"):
        m = r.metrics[split]
        want["rows", split] = str(m["n"])
        want["all (norm.)", split] = format(m["normalized"]["all"], ".4g")
        for o in STEWART_OUTPUTS:
            want[f"{o} (norm.)", split] = format(m["normalized"][o], ".4g")
            want[f"{o} ({STEWART_UNITS[o]})", split] = format(m["physical"][o], ".4g")
    assert cells(text) == want


def test_a_table_that_fits_wrapped_keeps_every_word_whole() -> None:
    # rich alone narrows the two text columns to the number's width, then all three evenly,
    # cutting the number; its longest words (20, 5, 5 characters) fit in 60 columns
    table = Table(title="notes")
    for col in ("value", "note", "more"):
        table.add_column(col)
    rows = [
        ("-1.2345678901234e-05", "a note of short words", "and more short words"),
        ("7", "words words words words", "words words words a b"),
    ]
    for row in rows:
        table.add_row(*row)
    text = laid_out(table, 60)
    check_lines(text, 60)
    assert "┃ value" in text  # not transposed: it fits wrapped
    lines = text.splitlines()
    for col in range(3):  # each column's words, top to bottom, are the cells' words in order
        seen = [
            w for line in lines if line.startswith("│") for w in line.split("│")[col + 1].split()
        ]
        assert seen == [w for row in rows for w in row[col].split()]


def test_a_table_too_wide_for_any_layout_is_left_to_rich() -> None:
    table = Table(show_header=False)
    table.add_column()
    table.add_column()
    table.add_row("a" * 30, "b" * 30)  # no header to transpose by, words wider than 40
    console = Console(width=40, file=io.StringIO())
    assert fit(console, table) == [table]
    assert all(c.width is None for c in table.columns)


def test_blocks_are_as_few_as_fit_and_as_even_as_can_be() -> None:
    assert _blocks(21, lambda b: len(b) <= 5) == [
        [0, 1, 2, 3, 4],
        [5, 6, 7, 8],
        [9, 10, 11, 12],
        [13, 14, 15, 16],
        [17, 18, 19, 20],
    ]
    assert _blocks(3, lambda b: len(b) <= 5) == [[0, 1, 2]]
    assert _blocks(3, lambda b: False) is None
    # blocks of uneven widths: the even split ([0, 1], [2], [3]) would not fit, the greedy does
    wide = {0, 1}
    assert _blocks(4, lambda b: sum(3 if i in wide else 1 for i in b) <= 4) == [[0], [1, 2], [3]]


@pytest.fixture
def no_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    """Standard streams that are no terminal (a pipe, a CI log), and no COLUMNS."""

    def not_a_terminal(fd: int = 1) -> os.terminal_size:
        raise OSError("not a terminal")

    monkeypatch.setattr(os, "get_terminal_size", not_a_terminal)
    monkeypatch.delenv("COLUMNS", raising=False)


@pytest.mark.usefixtures("no_terminal")
def test_without_a_terminal_the_consoles_are_wide(monkeypatch: pytest.MonkeyPatch) -> None:
    console = common._Console(file=io.StringIO())
    assert console.width == common.PIPED_WIDTH == 160
    assert common._Console(file=io.StringIO(), width=90).width == 90
    monkeypatch.setenv("COLUMNS", "100")
    assert console.width == 100
    monkeypatch.delenv("COLUMNS")
    monkeypatch.setattr(os, "get_terminal_size", lambda fd=1: os.terminal_size((120, 40)))
    assert console.width == 120


@pytest.mark.usefixtures("no_terminal")
def test_pkm_plan_piped_is_laid_out_to_160_columns_or_to_columns() -> None:
    args = ["plan", "--set", "problem.N=12"]
    piped = CliRunner().invoke(app, args)
    assert piped.exit_code == 0, piped.output
    lines = piped.stdout.splitlines()
    assert 80 < max(len(line) for line in lines) <= 160
    assert "┃ outer ┃ inner ┃" in piped.stdout  # the history one row per outer iteration
    narrow = CliRunner().invoke(app, args, env={"COLUMNS": "80"})
    assert narrow.exit_code == 0, narrow.output
    check_lines(narrow.stdout, 80)
    assert "┃ outer " in narrow.stdout  # transposed: the outer iterations as columns
