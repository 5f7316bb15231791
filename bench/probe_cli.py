"""Probe the installed ``pkm`` with bad inputs and faults; print what each one answers.

Not a test and not a benchmark: ``python -m bench.probe_cli [--only SUBSTRING] [--keep]``
runs every case against the ``pkm`` of this interpreter's environment (subprocesses, a fresh
temporary folder) and prints a table: case, exit code, traceback yes/no, verdict, message.

Verdicts: ``ok`` (the expected exit code and a one-line message holding every expected
fragment: the field or path, the value, what is allowed), ``vague`` (the right exit code but a
message that misses a fragment or spans several lines), ``silent`` (exit 0 where an error was
due), ``wrong`` (a check of the outcome failed: something written, a mix accepted, a worker
left running), ``traceback``, ``skipped`` (the fault cannot be made here: permissions as root
only via ``setpriv``, a full disk via a small tmpfs). The process exits 1 if any case is a
traceback, silent or wrong.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PKM = str(Path(sys.executable).with_name("pkm"))
PY = sys.executable
#: A data set that trains in seconds: 12 trajectories of N = 10 (enough for the online
#: planner's proposal models, so that ``pkm plan --model`` and ``pkm execute`` have one), 3 epochs.
SMALL = [
    "--set",
    "problem.N=10",
    "--set",
    "dataset.n_trajectories=12",
    "--set",
    "train.epochs=3",
    "--set",
    "evaluate.table2_N=[10]",
    "--set",
    "online.mlp_epochs=50",
]
#: A one-trajectory data set of another machine, generated in seconds (a loose solver).
TINY = [
    "--set",
    "problem.N=5",
    "--set",
    "dataset.n_trajectories=1",
    "--set",
    "solver.max_outer=2",
    "--set",
    "solver.max_inner=10",
    "--jobs",
    "1",
]
FIVE_BAR = ["--config", str(Path(__file__).resolve().parents[1] / "configs" / "five_bar.toml")]
STEWART = ["--set", "machine.kind=stewart"]
#: The longest one-line message that still reads as one (a list of 40 fields does not).
MAX_MESSAGE = 400
#: Generation slow enough to be caught in the act (4 chunks of 2 trajectories, N = 12).
SLOW = [
    "--set",
    "problem.N=12",
    "--set",
    "dataset.n_trajectories=8",
    "--set",
    "solver.batch_size=2",
]
NOBODY = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]


@dataclass
class Outcome:
    code: int
    out: str
    err: str
    problem: str | None = None  # a check of the outcome that failed
    skipped: str | None = None


@dataclass
class Case:
    name: str
    kind: str
    run: Callable[[Path], Outcome]
    expect: tuple[str, ...] = ()
    code: int = 1  # the right exit code (0: the input is fine and must work)
    verdict: str = field(default="", init=False)
    result: Outcome | None = field(default=None, init=False)


def pkm(
    *args: str,
    cwd: Path | None = None,
    prefix: list[str] | None = None,
    timeout: float = 300,
    env: dict[str, str] | None = None,
) -> Outcome:
    """Run ``pkm ARGS`` and capture it."""
    proc = subprocess.run(
        [*(prefix or []), PKM, *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )
    return Outcome(proc.returncode, proc.stdout, proc.stderr)


def python(code: str, cwd: Path | None = None) -> Outcome:
    proc = subprocess.run([PY, "-c", code], capture_output=True, text=True, cwd=cwd, timeout=300)
    return Outcome(proc.returncode, proc.stdout, proc.stderr)


# --- fixtures ------------------------------------------------------------------------------------


class Probe:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.n = 0
        self.base = root / "base"

    def fresh(self, name: str = "case") -> Path:
        self.n += 1
        d = self.root / f"{self.n:03d}-{name}"
        d.mkdir()
        return d

    def copy_base(self, name: str = "run") -> Path:
        d = self.fresh(name) / "run"
        shutil.copytree(self.base, d, symlinks=True)
        return d

    def build_base(self) -> None:
        for stage in ("generate", "cluster", "train"):
            r = pkm(stage, "--run-dir", str(self.base), *SMALL)
            if r.code != 0:
                raise SystemExit(f"setup: pkm {stage} failed:\n{r.err}")

    def other_run(self, kind: str) -> Path:
        """A run directory with the data set of machine ``kind`` (``five_bar``, ``stewart``),
        made once (:data:`TINY`)."""
        run = self.root / f"run-{kind}"
        if not run.exists():
            r = pkm(
                "generate",
                "--run-dir",
                str(run),
                *(FIVE_BAR if kind == "five_bar" else STEWART),
                *TINY,
            )
            if r.code != 0:
                raise SystemExit(f"setup: pkm generate ({kind}) failed:\n{r.err}")
        return run

    def write(self, name: str, text: str | bytes) -> Path:
        path = self.fresh("file") / name
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text)
        return path


def as_nobody() -> list[str] | None:
    """A command prefix that drops root to ``nobody`` (a permission cannot deny root)."""
    if os.geteuid() != 0:
        return []
    return NOBODY if shutil.which("setpriv") else None


def in_readonly(d: Path, args: Callable[[Path], list[str]]) -> Outcome:
    """``pkm ARGS`` writing into a read-only folder ``d/ro``, as a user it denies."""
    prefix = as_nobody()
    if prefix is None:
        return Outcome(0, "", "", skipped="no way to drop root")
    ro = d / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    d.chmod(0o755)
    return pkm(*args(ro), prefix=prefix, env={"MPLCONFIGDIR": str(d)})


def nothing_written(d: Path, outcome: Outcome) -> Outcome:
    if d.exists() and any(d.iterdir()):
        outcome.problem = f"wrote {sorted(p.name for p in d.iterdir())}"
    return outcome


#: The header of a pairs file of a planar machine.
PAIRS_HEADER = "x0,y0,xT,yT\n"


def with_model(
    command: str,
    model: Callable[[], Path],
    *args: str,
    pairs: str | None = None,
    tail: tuple[str, ...] = (),
) -> Callable[[Path], Outcome]:
    """The run of ``pkm COMMAND --model MODEL [--pairs FILE] ARGS TAIL --out FILE``: the pairs
    file written first (from ``pairs``), ``model()`` called then; a refused run must have
    written nothing."""

    def run(d: Path) -> Outcome:
        extra = []
        if pairs is not None:
            (d / "p.csv").write_text(pairs)
            extra = ["--pairs", str(d / "p.csv")]
        out = d / "out"
        r = pkm(
            command, "--model", str(model()), *extra, *args, *tail, "--out", str(out / "x.parquet")
        )
        return nothing_written(out, r) if r.code else r

    return run


def move_cases(
    name: str, kind: str, planner: Callable[..., Callable[[Path], Outcome]]
) -> list[Case]:
    """The bad moves a command that takes them refuses (``pkm plan --model``, ``pkm
    execute``): ``planner(*args, pairs=TEXT)`` is the run of the command ``name`` with them."""
    rows = PAIRS_HEADER
    return [
        Case(
            f"{name} --start outside",
            kind,
            planner("--start", "0.9", "-1.0", "--goal", "0", "-1.2"),
            ("start = (0.9, -1.0)", "outside the workspace"),
        ),
        Case(
            f"{name} --goal nan",
            kind,
            planner("--start", "0", "-1.0", "--goal", "nan", "-1.2"),
            ("goal = (nan, -1.2)", "finite"),
        ),
        Case(
            f"{name} --start == --goal",
            kind,
            planner("--start", "0", "-1.0", "--goal", "0", "-1.0"),
            ("start", "goal", "coincide"),
        ),
        Case(
            f"{name} --pairs duplicate rows",
            kind,
            planner(pairs=rows + "0,-1,0.3,-1.5\n0.1,-1,0.5,-1.2\n0,-1,0.3,-1.5\n"),
            ("rows 1 and 3", "same move"),
        ),
        Case(
            f"{name} --pairs start == goal",
            kind,
            planner(pairs=rows + "0,-1,0.3,-1.5\n0,-1,0,-1\n"),
            ("row 2", "coincide"),
        ),
        Case(
            f"{name} --pairs non-numeric",
            kind,
            planner(pairs=rows + "0,-1,x,-1.5\n"),
            ("row 1, column xT", "not a number"),
        ),
        Case(
            f"{name} --pairs outside",
            kind,
            planner(pairs=rows + "0,-1,0.3,-7\n"),
            ("row 1, column yT", "outside"),
        ),
        Case(
            f"{name} --pairs missing column",
            kind,
            planner(pairs="x0,y0,xT\n0,-1,0.3\n"),
            ("missing column(s) yT",),
        ),
    ]


# --- cases ---------------------------------------------------------------------------------------


def config_cases() -> list[Case]:
    big = "9" * 5000
    rows = [
        ("machine.m_ee=inf", ("machine.m_ee", "inf", "finite")),
        ("machine.m_ee=nan", ("machine.m_ee", "nan", "finite")),
        ("machine.m_ee=-1", ("machine.m_ee", "-1", "> 0")),
        ("machine.m_ee=abc", ("machine.m_ee", "abc", "number")),
        ("machine.m_ee=true", ("machine.m_ee", "True", "number")),
        ("problem.N=100000", ("problem.N", "100000", "at most 1000", "memory")),
        ("problem.N=2000", ("problem.N", "2000", "at most 1000")),
        ("problem.N=1", ("problem.N", "at least 2")),
        ("problem.N=1.5", ("problem.N", "1.5", "integer")),
        (f"problem.N={big}", ("problem.N", "digits")),
        (f"machine.m_ee={'9' * 4000}", ("machine.m_ee", "digits", "finite")),
        (
            "dataset.n_trajectories=1000000000000",
            ("dataset.n_trajectories", "1000000000000", "1000000"),
        ),
        ("dataset.n_trajectories=0", ("dataset.n_trajectories", "[1,")),
        ("nosection.key=1", ("nosection", "unknown section")),
        ("machine.nokey=1", ("machine.nokey", "unknown key")),
        ("machine.m_ee", ("machine.m_ee", "expected section.key=value")),
        ("=1", ("expected section.key=value",)),
        ("limits.tau_max=[1,2,3]", ("limits.tau_max", "2 values")),
        ("limits.tau_max=[1,", ("limits.tau_max", "list")),
        ("train.seed=-1", ("train.seed", "-1", "2**63")),
        ("train.seed=1180591620717411303424", ("train.seed", "64 bits")),
        ("evaluate.seed=-5", ("evaluate.seed", "-5")),
        ("problem.integrator=euler", ("problem.integrator", "euler", "exact, rk4, abm4")),
        ("problem.integrator=" + "x" * 3000, ("problem.integrator", "allowed")),
        ("workspace.x_max=-0.9", ("workspace.x_max", "workspace.x_min")),
        ("limits.T_max=-inf", ("limits.T_max", "finite")),
        ("solver.batch_size=0", ("solver.batch_size", "at least 1")),
        ("evaluate.table2_N=[5000]", ("evaluate.table2_N", "5000", "1000")),
        ("evaluate.table2_N=[]", ("evaluate.table2_N",)),
        ("problem.substeps=1000000", ("problem.substeps", "1000000", "1000")),
        ("dataset.train_fraction=2", ("dataset.train_fraction", "[0, 1]")),
        ("cluster.accept_ratio=0.5", ("cluster.reject_ratio", "cluster.accept_ratio")),
        ("machine.L=0.3", ("machine.L", "reach")),
        ("limits.h_max=0.001", ("limits.h_max", "limits.h_min")),
    ]
    cases = [
        Case(
            f"--set {item[:40]}",
            "config",
            lambda _d, item=item: pkm("config", "--set", item),
            expect,
        )
        for item, expect in rows
    ]

    def config_file(text: str | bytes) -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            path = d / "c.toml"
            path.write_bytes(text if isinstance(text, bytes) else text.encode())
            return pkm("config", "--config", str(path))

        return run

    cases += [
        Case(
            "--config missing",
            "config",
            lambda d: pkm("config", "--config", str(d / "no.toml")),
            ("--config", "no.toml", "No such file"),
        ),
        Case(
            "--config is a directory",
            "config",
            lambda d: pkm("config", "--config", str(d)),
            ("--config", "directory"),
        ),
        Case(
            "--config invalid TOML",
            "config",
            config_file("[machine\nm_ee = 1"),
            ("--config", "c.toml", "not valid TOML"),
        ),
        Case(
            "--config binary junk",
            "config",
            config_file(b"\xff\xfe\x00junk"),
            ("--config", "c.toml", "UTF-8"),
        ),
        Case(
            "--config 5000-digit integer",
            "config",
            config_file(f"[problem]\nN = {big}\n"),
            ("--config", "digits"),
        ),
        Case(
            "--config unknown section",
            "config",
            config_file("[nope]\nx = 1\n"),
            ("nope", "unknown configuration section"),
        ),
        Case(
            "--config section not a table",
            "config",
            config_file("machine = 1\n"),
            ("machine", "table"),
        ),
    ]
    return cases


def plan_cases(p: Probe) -> list[Case]:
    def out_in(sub: str, option: str, name: str) -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            target = d / sub / name
            r = pkm("plan", option, str(target))
            return nothing_written(d / sub, r) if r.code else r

        return run

    def under_file(d: Path) -> Outcome:
        (d / "f").write_text("x")
        return pkm("plan", "--out", str(d / "f" / "x.parquet"), "--set", "problem.N=10")

    def dir_named(d: Path) -> Outcome:
        (d / "x.parquet").mkdir()
        return pkm("plan", "--out", str(d / "x.parquet"), "--set", "problem.N=10")

    def unwritable(d: Path) -> Outcome:
        return in_readonly(
            d, lambda ro: ["plan", "--out", str(ro / "x.parquet"), "--set", "problem.N=10"]
        )

    def disk_full(d: Path) -> Outcome:
        with full_disk(d) as mount:
            if mount is None:
                return Outcome(0, "", "", skipped="cannot mount a small tmpfs")
            return pkm("plan", "--out", str(mount / "x.parquet"), "--set", "problem.N=10")

    def passage_two(d: Path) -> Outcome:
        r = pkm("plan", "--passage", "0", "-1.4", "--passage", "0.4 -1.1", "--json")
        try:
            planned = json.loads(r.out).get("passage_errors")
        except ValueError:
            planned = None
        if planned is None or len(planned) != 2:
            r.problem = f"passages planned: {planned}"
        return r

    return [
        Case(
            "plan --start outside",
            "plan",
            lambda d: pkm("plan", "--start", "0.9", "-1.0"),
            ("start = (0.9, -1.0)", "outside the workspace"),
        ),
        Case(
            "plan --start a b",
            "plan",
            lambda d: pkm("plan", "--start", "a", "b"),
            ("--start", "a"),
            code=2,
        ),
        Case(
            "plan --passage 0.1 (one number)",
            "plan",
            lambda d: pkm("plan", "--passage", "0.1"),
            ("--passage '0.1'", "two numbers"),
        ),
        Case(
            "plan --passage 0.1 --json",
            "plan",
            lambda d: pkm("plan", "--passage", "0.1", "--json"),
            ("--passage", "two numbers"),
        ),
        Case("plan --passage X Y twice (SPEC form + quoted)", "plan", passage_two, (), code=0),
        Case(
            "plan --passage outside",
            "plan",
            lambda d: pkm("plan", "--passage", "0.9", "-1.0"),
            ("passage 1", "outside the workspace"),
        ),
        Case(
            "plan --circle --passage",
            "plan",
            lambda d: pkm("plan", "--circle", "--passage", "0", "-1.4"),
            ("--circle", "--passage"),
        ),
        Case(
            "plan --out x.csv",
            "plan",
            out_in(".", "--out", "x.csv"),
            ("--out", "x.csv", ".parquet"),
        ),
        Case(
            "plan --plot x.xyz", "plan", out_in(".", "--plot", "x.xyz"), ("--plot", "x.xyz", ".png")
        ),
        Case(
            "plan --out existing directory", "plan", dir_named, ("--out", "x.parquet", "directory")
        ),
        Case("plan --out under a file", "plan", under_file, ("--out", "f", "is a file")),
        Case(
            "plan --out missing folder (created)",
            "plan",
            out_in("new/sub", "--out", "x.parquet"),
            (),
            code=0,
        ),
        Case("plan --out unwritable folder", "fs", unwritable, ("x.parquet", "permission denied")),
        Case("plan --out disk full", "fs", disk_full, ("x.parquet", "no space left")),
        Case(
            "plan --energy-only T_max=20",
            "plan",
            lambda d: pkm("plan", "--energy-only", "--set", "limits.T_max=20"),
            ("energy-only", "T_max / N"),
        ),
        Case(
            "plan problem.N=2000",
            "plan",
            lambda d: pkm("plan", "--set", "problem.N=2000"),
            ("problem.N", "2000", "at most 1000"),
        ),
    ]


def pairs_cases(p: Probe) -> list[Case]:
    def with_pairs(
        text: str | bytes, name: str = "p.csv", *extra: str
    ) -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            path = d / name
            path.write_bytes(text if isinstance(text, bytes) else text.encode())
            run_dir = d / "run"
            return nothing_written(
                run_dir, pkm("generate", "--pairs", str(path), "--run-dir", str(run_dir), *extra)
            )

        return run

    ok_rows = "x0,y0,xT,yT\n0,-1,0.3,-1.5\n"
    return [
        Case(
            "--pairs missing file",
            "pairs",
            lambda d: pkm("generate", "--pairs", str(d / "no.csv"), "--run-dir", str(d / "r")),
            ("--pairs", "no.csv", "not found"),
        ),
        Case("--pairs .txt", "pairs", with_pairs(ok_rows, "p.txt"), ("--pairs", "p.txt", ".csv")),
        Case(
            "--pairs a directory",
            "pairs",
            lambda d: pkm("generate", "--pairs", str(d), "--run-dir", str(d / "r")),
            ("--pairs", "is a directory"),
        ),
        Case(
            "--pairs duplicate rows",
            "pairs",
            with_pairs("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0.1,-1,0.5,-1.2\n0,-1,0.3,-1.5\n"),
            ("rows 1 and 3", "same move"),
        ),
        Case(
            "--pairs start == goal",
            "pairs",
            with_pairs("x0,y0,xT,yT\n0,-1,0,-1\n"),
            ("row 1", "0 m apart", "min_distance = 0.2"),
        ),
        Case(
            "--pairs closer than min_distance",
            "pairs",
            with_pairs("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0,-1,0.1,-1.05\n"),
            ("row 2", "min_distance"),
        ),
        Case(
            "--pairs non-numeric",
            "pairs",
            with_pairs("x0,y0,xT,yT\n0,-1,zero,-1.5\n"),
            ("row 1, column xT", "'zero'", "not a number"),
        ),
        Case(
            "--pairs NaN",
            "pairs",
            with_pairs("x0,y0,xT,yT\n0,nan,0.3,-1.5\n"),
            ("row 1, column y0", "NaN"),
        ),
        Case(
            "--pairs outside workspace",
            "pairs",
            with_pairs("x0,y0,xT,yT\n0,-1,5,-1.5\n"),
            ("row 1, column xT", "outside the workspace"),
        ),
        Case(
            "--pairs 5000 digits",
            "pairs",
            with_pairs(f"x0,y0,xT,yT\n0,-1,{'9' * 5000},-1.5\n"),
            ("row 1, column xT", "outside the workspace"),
        ),
        Case("--pairs empty file", "pairs", with_pairs(""), ("--pairs", "p.csv")),
        Case("--pairs header only", "pairs", with_pairs("x0,y0,xT,yT\n"), ("no rows",)),
        Case(
            "--pairs missing column",
            "pairs",
            with_pairs("x0,y0,xT\n0,-1,0.3\n"),
            ("missing column(s) yT",),
        ),
        Case(
            "--pairs binary junk",
            "pairs",
            with_pairs(b"\x00\xff\x10\x80" * 50),
            ("--pairs", "p.csv"),
        ),
        Case(
            "--pairs corrupt parquet",
            "pairs",
            with_pairs(b"PAR1 not really", "p.parquet"),
            ("--pairs", "p.parquet", "not a readable Parquet file", "magic bytes"),
        ),
        Case(
            "--pairs with --n-trajectories",
            "pairs",
            with_pairs(ok_rows, "p.csv", "--n-trajectories", "3"),
            ("exclude each other",),
        ),
    ]


def generate_cases(p: Probe) -> list[Case]:
    def run_dir_file(d: Path) -> Outcome:
        (d / "f").write_text("x")
        return pkm("generate", "--run-dir", str(d / "f"), *SMALL)

    def run_dir_under_file(d: Path) -> Outcome:
        (d / "f").write_text("x")
        return pkm("generate", "--run-dir", str(d / "f" / "run"), *SMALL)

    def unwritable(d: Path) -> Outcome:
        return in_readonly(d, lambda ro: ["generate", "--run-dir", str(ro / "run"), *SMALL])

    def disk_full(d: Path) -> Outcome:
        with full_disk(d, keep=40_000) as mount:
            if mount is None:
                return Outcome(0, "", "", skipped="cannot mount a small tmpfs")
            return pkm("generate", "--run-dir", str(mount / "run"), *SMALL, "--jobs", "1")

    def table_is_dir(d: Path) -> Outcome:
        run = p.copy_base()
        (run / "dataset" / "samples.parquet").unlink()
        (run / "dataset" / "samples.parquet").mkdir()
        return pkm("generate", "--run-dir", str(run), *SMALL, "--jobs", "1")

    def jobs_1000(d: Path) -> Outcome:
        r = pkm(
            "generate",
            "--run-dir",
            str(d / "run"),
            *SMALL,
            "--set",
            "solver.batch_size=4",
            "--jobs",
            "1000",
        )
        extra = json.loads((d / "run" / "dataset" / "manifest.json").read_text())["extra"]
        if extra["run"].get("workers", 1000) >= 1000:
            r.problem = f"workers recorded: {extra['run']}"
        return r

    def other_config(d: Path) -> Outcome:
        return pkm("generate", "--run-dir", str(p.copy_base()), *SMALL, "--seed", "3")

    return [
        Case("generate --run-dir is a file", "fs", run_dir_file, ("f", "not a directory")),
        Case(
            "generate --run-dir under a file",
            "fs",
            run_dir_under_file,
            ("f", "is a file, not a directory"),
        ),
        Case("generate --run-dir unwritable", "fs", unwritable, ("ro", "permission denied")),
        Case("generate disk full", "fs", disk_full, ("no space left",)),
        Case(
            "generate: a table path is a directory",
            "fs",
            table_is_dir,
            ("samples.parquet", "directory"),
        ),
        Case(
            "generate --n-trajectories 10^12",
            "generate",
            lambda d: nothing_written(
                d / "r",
                pkm("generate", "--n-trajectories", "1000000000000", "--run-dir", str(d / "r")),
            ),
            ("dataset.n_trajectories", "1000000000000", "1000000"),
        ),
        Case(
            "generate --n-trajectories 0",
            "generate",
            lambda d: pkm("generate", "--n-trajectories", "0", "--run-dir", str(d / "r")),
            ("dataset.n_trajectories = 0",),
        ),
        Case(
            "generate --seed -1",
            "generate",
            lambda d: pkm("generate", "--seed", "-1", "--run-dir", str(d / "r")),
            ("dataset.seed = -1",),
        ),
        Case(
            "generate --seed 5000 digits",
            "generate",
            lambda d: pkm("generate", "--seed", "9" * 5000, "--run-dir", str(d / "r")),
            ("--seed", "5000 digits", "[0, 2**63 - 1]"),
            code=2,
        ),
        Case(
            "generate --jobs 0",
            "generate",
            lambda d: pkm("generate", "--jobs", "0", "--run-dir", str(d / "r")),
            ("--jobs 0", "at least 1"),
        ),
        Case("generate --jobs 1000 records the workers used", "generate", jobs_1000, (), code=0),
        Case(
            "generate --backend foo",
            "generate",
            lambda d: pkm("generate", "--backend", "foo", "--run-dir", str(d / "r")),
            ("--backend", "foo"),
            code=2,
        ),
        Case(
            "generate --scheduler without dask",
            "generate",
            lambda d: pkm("generate", "--scheduler", "tcp://x:1", "--run-dir", str(d / "r")),
            ("--scheduler", "--backend dask"),
        ),
        Case(
            "generate --scheduler unreachable",
            "generate",
            lambda d: pkm(
                "generate",
                "--backend",
                "dask",
                "--scheduler",
                "tcp://127.0.0.1:9",
                "--run-dir",
                str(d / "r"),
                *SMALL,
            ),
            ("--scheduler", "cannot connect"),
        ),
        Case(
            "generate other config into a data set",
            "generate",
            other_config,
            ("dataset.seed: 2024 -> 3", "--force"),
        ),
        Case(
            "generate problem.N=100000",
            "generate",
            lambda d: pkm("generate", "--run-dir", str(d / "r"), "--set", "problem.N=100000"),
            ("problem.N", "at most 1000"),
        ),
    ]


def stage_cases(p: Probe) -> list[Case]:
    def damaged(d: Path) -> Outcome:
        run = p.copy_base()
        with (run / "dataset" / "samples.parquet").open("r+b") as f:
            f.seek(100)
            f.write(b"\x00\x01\x02")
        return pkm("cluster", "--run-dir", str(run), *SMALL, "--force")

    def stale_clusters(d: Path) -> Outcome:
        run = p.copy_base()
        pkm("cluster", "--run-dir", str(run), *SMALL, "--set", "cluster.radius=0.6")
        return pkm("train", "--run-dir", str(run), *SMALL)

    def model_is_file(d: Path) -> Outcome:
        run = p.copy_base()
        shutil.rmtree(run / "model")
        (run / "model").write_text("x")
        return pkm("train", "--run-dir", str(run), *SMALL)

    def unwritable_model(d: Path) -> Outcome:
        prefix = as_nobody()
        if prefix is None:
            return Outcome(0, "", "", skipped="no way to drop root")
        run = p.copy_base()
        for q in [run, *run.rglob("*")]:
            q.chmod(0o755 if q.is_dir() else 0o644)
        d.chmod(0o755)
        return pkm(
            "train",
            "--run-dir",
            str(run),
            *SMALL,
            "--force",
            prefix=prefix,
            env={"MPLCONFIGDIR": str(d)},
        )

    def no_check_rows(d: Path) -> Outcome:
        s = [*SMALL, "--set", "dataset.train_fraction=0.75", "--set", "dataset.test_fraction=0.25"]
        run = d / "run"
        for stage in ("generate", "cluster"):
            r = pkm(stage, "--run-dir", str(run), *s)
            if r.code:
                return r
        r = pkm("train", "--run-dir", str(run), *s)
        if "lowest checking RMS" in r.out:
            r.problem = "claims a lowest checking RMS without checking rows"
        elif "no checking rows" not in r.out:
            r.problem = "does not say that there are no checking rows"
        return r

    def being_written(d: Path, *extra: str) -> Outcome:
        run = d / "run"
        proc = subprocess.Popen(
            [PKM, "generate", "--run-dir", str(run), *SLOW, "--jobs", "1"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_for_lock(run / ".dataset.lock")
            return pkm("cluster", "--run-dir", str(run), *SLOW, *extra)
        finally:
            proc.kill()
            proc.wait()

    def report_is_file(d: Path) -> Outcome:
        run = p.copy_base()
        (run / "report").write_text("x")
        return pkm("evaluate", "--run-dir", str(run), *SMALL)

    def train_waits(d: Path) -> Outcome:
        run = p.copy_base()
        first = subprocess.Popen(
            [PKM, "train", "--run-dir", str(run), *SMALL, "--set", "train.epochs=40", "--force"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_for_lock(run / ".model.lock")
            refused = pkm("train", "--run-dir", str(run), *SMALL, "--force")
            waited = pkm("train", "--run-dir", str(run), *SMALL, "--force", "--wait")
            if first.poll() is None or waited.code != 0:
                refused.problem = f"--wait returned {waited.code} while the first ran"
            return refused
        finally:
            first.kill()
            first.wait()

    def evaluate_while_training(d: Path) -> Outcome:
        run = p.copy_base()
        # long enough to be still running when evaluate reads (killed right after)
        first = subprocess.Popen(
            [PKM, "train", "--run-dir", str(run), *SMALL, "--set", "train.epochs=2000", "--force"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            wait_for_lock(run / ".model.lock")
            time.sleep(0.5)
            return pkm("evaluate", "--run-dir", str(run), *SMALL)
        finally:
            first.kill()
            first.wait()

    return [
        Case(
            "train while another train runs (then --wait)",
            "stage",
            train_waits,
            ("model is being written by `pkm train` (PID", "--wait"),
        ),
        # the old model stays published (and verified) until train writes the new one
        Case("evaluate while the model is retrained", "stage", evaluate_while_training, (), code=0),
        Case(
            "cluster --set cluster.radius=inf",
            "stage",
            lambda d: pkm(
                "cluster", "--run-dir", str(p.copy_base()), *SMALL, "--set", "cluster.radius=inf"
            ),
            ("cluster.radius", "finite"),
        ),
        Case(
            "generate min_distance beyond the workspace",
            "generate",
            lambda d: nothing_written(
                d / "r",
                pkm("generate", "--run-dir", str(d / "r"), "--set", "dataset.min_distance=5"),
            ),
            ("dataset.min_distance = 5.0", "workspace diagonal"),
        ),
        Case(
            "plan --start nan",
            "plan",
            lambda d: pkm("plan", "--start", "nan", "-1.2"),
            ("start = (nan, -1.2)", "finite"),
        ),
        Case(
            "cluster without data set",
            "stage",
            lambda d: nothing_written(d / "r", pkm("cluster", "--run-dir", str(d / "r"))),
            ("dataset not found", "pkm generate"),
        ),
        Case(
            "cluster --run-dir is a file",
            "fs",
            lambda d: (d / "f").write_text("x") and pkm("cluster", "--run-dir", str(d / "f")),
            ("f", "is a file, not a run directory"),
        ),
        Case(
            "cluster: data set of another problem",
            "stage",
            lambda d: pkm("cluster", "--run-dir", str(p.copy_base())),
            ("another problem", "problem.N: 10 -> 20", "pkm cluster"),
        ),
        Case(
            "train: data set of another problem",
            "stage",
            lambda d: pkm("train", "--run-dir", str(p.copy_base())),
            ("another problem", "problem.N: 10 -> 20", "pkm train"),
        ),
        Case(
            "evaluate: data set of another problem",
            "stage",
            lambda d: pkm("evaluate", "--run-dir", str(p.copy_base())),
            ("another problem", "problem.N: 10 -> 20"),
        ),
        Case(
            "cluster: damaged samples.parquet",
            "stage",
            damaged,
            ("samples.parquet", "changed", "pkm generate --force"),
        ),
        Case(
            "train without clusters",
            "stage",
            lambda d: pkm("train", "--run-dir", str(_without(p.copy_base(), "clusters")), *SMALL),
            ("clusters not found", "pkm cluster"),
        ),
        Case(
            "train: stale clusters",
            "stage",
            stale_clusters,
            ("stale", "cluster.radius", "pkm cluster"),
        ),
        Case(
            "evaluate without model",
            "stage",
            lambda d: pkm("evaluate", "--run-dir", str(_without(p.copy_base(), "model")), *SMALL),
            ("model not found", "pkm train"),
        ),
        Case("train: model folder is a file", "fs", model_is_file, ("model", "not a directory")),
        Case("train: run dir unwritable", "fs", unwritable_model, ("run: permission denied",)),
        Case(
            "evaluate: report folder is a file", "fs", report_is_file, ("report", "not a directory")
        ),
        Case("train without checking rows", "stage", no_check_rows, (), code=0),
        Case(
            "cluster --wait while the data set is written",
            "stage",
            lambda d: being_written(d, "--wait"),
            (),
            code=0,
        ),
        Case(
            "cluster while the data set is written",
            "stage",
            being_written,
            ("being written by `pkm generate` (PID",),
        ),
    ]


def _without(run: Path, stage: str) -> Path:
    shutil.rmtree(run / stage)
    return run


def model_cases(p: Probe) -> list[Case]:
    def load(code: str, edit: Callable[[Path], None] | None = None) -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            model = p.copy_base() / "model"
            if edit is not None:
                edit(model)
            return python(
                "import sys\nfrom pkmpipe import OnlinePlanner\nfrom pkmpipe.exceptions import "
                "PkmpipeError\ntry:\n"
                f"    p = OnlinePlanner.load({str(model)!r})\n"
                + "".join(f"    {line}\n" for line in code.splitlines())
                + "except PkmpipeError as e:\n    print(f'error: {e}', file=sys.stderr)\n"
                "    sys.exit(1)\n"
            )

        return run

    def tamper(model: Path) -> None:
        with np.load(model / "params.npz") as f:
            arrays = dict(f)
        arrays["p"] = 30 * arrays["p"]
        np.savez(model / "params.npz", **arrays)

    def half_written(model: Path) -> None:
        run = p.copy_base()
        pkm("train", "--run-dir", str(run), *SMALL, "--set", "train.ridge=0.5")
        shutil.copy(run / "model" / "params.npz", model / "params.npz")

    def edit_json(model: Path) -> None:
        meta = json.loads((model / "model.json").read_text())
        meta["eps"] = 0.01
        (model / "model.json").write_text(json.dumps(meta))

    def old_format(model: Path) -> None:
        meta = json.loads((model / "model.json").read_text())
        meta["version"] = 2
        (model / "model.json").write_text(json.dumps(meta))
        (model / "manifest.json").unlink()

    return [
        Case(
            "load: params.npz edited (forces x30)",
            "model",
            load("pass", tamper),
            ("params.npz", "does not match", "content hash"),
        ),
        Case(
            "load: killed between params.npz and model.json",
            "model",
            load("pass", half_written),
            ("params.npz", "half-written"),
        ),
        Case(
            "load: model.json edited",
            "model",
            load("pass", edit_json),
            ("model.json", "own content hash"),
        ),
        Case(
            "load: format 2 without a manifest",
            "model",
            load("pass", old_format),
            ("format version 2", "no content hashes"),
        ),
        Case(
            "load: missing directory",
            "model",
            lambda d: python(
                "import sys\nfrom pkmpipe import OnlinePlanner\nfrom "
                "pkmpipe.exceptions import PkmpipeError\ntry:\n"
                f"    OnlinePlanner.load({str(d / 'nope')!r})\n"
                "except PkmpipeError as e:\n    sys.exit(f'error: {e}')\n"
            ),
            ("model.json is missing",),
        ),
        Case(
            "predict: empty input gives (0, 3)",
            "model",
            load("out = p.predict([])\nassert out.shape == (0, 3), out.shape"),
            (),
            code=0,
        ),
        Case(
            "predict: non-numeric",
            "model",
            load("p.predict([['a', 'b', 'c', 'd']])"),
            ("inputs must be numbers",),
        ),
        Case(
            "predict: x = 50 m warns",
            "model",
            load(
                "import warnings\nwith warnings.catch_warnings(record=True) as w:\n"
                "    warnings.simplefilter('always')\n    p.predict([50, -1.2, 0, 0])\n"
                "if w:\n    sys.exit(f'error: {w[0].category.__name__}: {w[0].message}')"
            ),
            ("x = 50 m", "outside the trusted box"),
        ),
        Case(
            "predict: x = 50 m, extrapolate='raise'",
            "model",
            load("p.predict([50, -1.2, 0, 0], extrapolate='raise')"),
            ("x = 50 m", "extrapolation"),
        ),
    ]


def online_cases(p: Probe) -> list[Case]:
    """``pkm plan --model`` (the multi-stage online planner) and ``--pairs`` with it."""

    def model_of(edit: Callable[[Path], None] | None = None) -> Path:
        model = p.copy_base() / "model"
        if edit is not None:
            edit(model)
        return model

    def plan_model(
        *args: str, edit: Callable[[Path], None] | None = None, pairs: str | None = None
    ) -> Callable[[Path], Outcome]:
        return with_model("plan", lambda: model_of(edit), *args, pairs=pairs)

    def tamper_npz(model: Path) -> None:
        path = model / "proposal" / "mlp.npz"
        with np.load(path) as f:
            arrays = dict(f)
        name = sorted(arrays)[0]
        arrays[name] = 30 * arrays[name]
        np.savez(path, **arrays)

    def edit_description(model: Path) -> None:
        path = model / "proposal" / "proposal.json"
        doc = json.loads(path.read_text())
        doc["config"]["limits"]["v_max"] = 5.0  # the planner would plan 25x faster moves
        path.write_text(json.dumps(doc))

    def half_written(model: Path) -> None:
        other = p.copy_base()
        pkm("train", "--run-dir", str(other), *SMALL, "--set", "online.seed=7", "--force")
        shutil.copy(other / "model" / "proposal" / "mlp.npz", model / "proposal" / "mlp.npz")

    def no_proposal(model: Path) -> None:
        shutil.rmtree(model / "proposal")

    def no_description(model: Path) -> None:
        (model / "proposal" / "proposal.json").unlink()

    def missing_dir(d: Path) -> Outcome:
        return pkm("plan", "--model", str(d / "nope"))

    def model_is_file(d: Path) -> Outcome:
        (d / "m").write_text("x")
        return pkm("plan", "--model", str(d / "m"))

    def learned_json(d: Path) -> Outcome:
        # the learned stage alone may or may not verify on a 3-epoch model: either answer is
        # right if stdout is the JSON summary of a learned plan and stderr one line
        r = pkm("plan", "--model", str(p.base), "--no-refine", "--json")
        try:
            doc = json.loads(r.out)
        except ValueError:
            r.problem = "stdout is not JSON"
            return r
        if doc.get("stage") != "learned" or doc.get("n_inner") != 0:
            r.problem = f"--no-refine planned stage {doc.get('stage')!r}, {doc.get('n_inner')} ALD iterations"
        if r.code not in (0, 1) or len(r.err.strip().splitlines()) > 1:
            r.problem = f"exit {r.code}, stderr {r.err.strip()[:80]!r}"
        return Outcome(0, r.out, "", r.problem)

    def pairs_json(d: Path) -> Outcome:
        (d / "p.csv").write_text("x0,y0,xT,yT\n0,-1,0.3,-1.5\n0.1,-1.2,-0.4,-1.0\n")
        r = pkm(
            "plan",
            "--model",
            str(p.base),
            "--pairs",
            str(d / "p.csv"),
            "--json",
            "--out",
            str(d / "m.parquet"),
        )
        try:
            doc = json.loads(r.out)
        except ValueError:
            r.problem = "stdout is not JSON"
            return r
        if not isinstance(doc, list) or len(doc) != 2:
            r.problem = f"JSON summary of {len(doc)} moves for 2 rows"
        elif not (d / "m.parquet").is_file() or not (d / "m.moves.csv").is_file():
            r.problem = f"wrote {sorted(q.name for q in d.iterdir())}"
        return r

    rows = PAIRS_HEADER
    return [
        Case(
            "plan --model: missing directory",
            "online",
            missing_dir,
            ("--model", "nope", "no such directory"),
        ),
        Case("plan --model: a file", "online", model_is_file, ("--model", "is a file")),
        Case(
            "plan --model: no proposal models",
            "online",
            plan_model(edit=no_proposal),
            ("no proposal models", "pkm train"),
        ),
        Case(
            "plan --model: proposal npz edited",
            "online",
            plan_model(edit=tamper_npz),
            ("mlp.npz", "does not match", "SHA-256"),
        ),
        Case(
            "plan --model: proposal.json edited",
            "online",
            plan_model(edit=edit_description),
            ("proposal.json", "does not match"),
        ),
        Case(
            "plan --model: half-written (npz of another train)",
            "online",
            plan_model(edit=half_written),
            ("mlp.npz", "half-written"),
        ),
        Case(
            "plan --model: proposal.json missing",
            "online",
            plan_model(edit=no_description),
            ("proposal.json is missing",),
        ),
        Case(
            "plan --model: trained for another problem",
            "online",
            plan_model("--set", "problem.N=12"),
            ("trained for another", "problem.N: 10 -> 12"),
        ),
        Case(
            "plan --model: trained for another machine kind",
            "online",
            plan_model("--set", "machine.kind=five_bar"),
            ("trained for another", "machine.kind: biglide -> five_bar"),
        ),
        Case(
            "plan --model: config of another machine",
            "online",
            plan_model(*FIVE_BAR),
            ("trained for another", "machine.kind: biglide -> five_bar"),
        ),
        *move_cases("plan --model", "online", plan_model),
        Case(
            "plan --model --pairs --start together",
            "online",
            plan_model("--start", "0", "-1", pairs=rows + "0,-1,0.3,-1.5\n"),
            ("--pairs", "--start"),
        ),
        Case(
            "plan --model --passage",
            "online",
            plan_model("--passage", "0", "-1.4"),
            ("--model", "--passage"),
        ),
        Case(
            "plan --no-refine --refine-all",
            "online",
            plan_model("--no-refine", "--refine-all"),
            ("--no-refine", "--refine-all", "contradict"),
        ),
        Case(
            "plan --no-refine without --model",
            "online",
            lambda d: pkm("plan", "--no-refine"),
            ("--no-refine", "--model"),
        ),
        Case(
            "plan --model --out x.csv",
            "online",
            lambda d: nothing_written(
                d, pkm("plan", "--model", str(p.base), "--out", str(d / "x.csv"))
            ),
            ("--out", "x.csv", ".parquet"),
        ),
        Case(
            "plan --model --plot x.jpg",
            "online",
            lambda d: nothing_written(
                d, pkm("plan", "--model", str(p.base), "--plot", str(d / "x.jpg"))
            ),
            ("--plot", "x.jpg", ".png"),
        ),
        Case("plan --model --no-refine --json", "online", learned_json, (), code=0),
        Case("plan --model --pairs --json --out (2 moves)", "online", pairs_json, (), code=0),
    ]


def execute_cases(p: Probe) -> list[Case]:
    """``pkm execute``: plant keys, noise, the moves, the model, the output."""
    one = ["--start", "0", "-1", "--goal", "0.3", "-1.5"]

    def execute(
        *args: str, model: Path | None = None, pairs: str | None = None, small: bool = True
    ) -> Callable[[Path], Outcome]:
        tail = (*(SMALL if small else []), "--no-optimum")
        return with_model(
            "execute", lambda: model or p.base / "model", *args, pairs=pairs, tail=tail
        )

    def tampered(d: Path) -> Outcome:
        run = p.copy_base()
        with np.load(run / "model" / "params.npz") as f:
            arrays = dict(f)
        arrays["p"] = 30 * arrays["p"]
        np.savez(run / "model" / "params.npz", **arrays)
        return execute(*one, model=run / "model")(d)

    def run_dir_model(d: Path) -> Outcome:
        r = execute(*one, model=p.base)(d)
        if r.code == 0 and not (d / "out" / "x.parquet").is_file():
            r.problem = "no --out written"
        return r

    def model_config(d: Path) -> Outcome:
        """Without --config/--set, the model's own configuration (as `pkm plan --model`)."""
        return execute(*one, "--controller", "replan", small=False)(d)

    options = [  # one bad option each: OPTION VALUE, what the message names besides OPTION
        ("--plant-set", "machine.foo=1", ("machine.foo", "unknown key", "allowed")),
        ("--plant-set", "machine.m_ee=-1", ("machine.m_ee", "-1", "> 0")),
        ("--plant-set", "machine.m_ee=inf", ("machine.m_ee", "inf", "finite")),
        ("--plant-set", "machine.m_ee=1e400", ("machine.m_ee", "finite")),
        ("--plant-set", "problem.N=5", ("problem", "only machine.*")),
        ("--plant-set", "machine.kind=five_bar", ("machine.kind", "biglide")),
        ("--plant-set", "machine.m_ee", ("machine.m_ee", "expected section.key=value")),
        ("--plant-set", "machine.L=0.3", ("machine.L", "reach")),
        ("--noise", "0.7", ("0.7", "[0, 0.5]")),
        ("--noise", "-0.1", ("-0.1", "[0, 0.5]")),
        ("--noise", "inf", ("inf", "finite")),
        ("--seed", "-3", ("-3",)),
    ]
    rows = PAIRS_HEADER
    return [
        *(
            Case(
                f"execute {option} {value}",
                "execute",
                execute(*one, option, value),
                (option, *expect),
            )
            for option, value, expect in options
        ),
        Case(
            "execute --seed 5000 digits",
            "execute",
            execute(*one, "--seed", "9" * 5000),
            ("--seed", "5000 digits", "[0, 2**63 - 1]"),
            code=2,
        ),
        Case(
            "execute without --model",
            "execute",
            lambda d: pkm("execute", *one),
            ("--model",),
            code=2,
        ),
        Case(
            "execute --model missing",
            "execute",
            execute(*one, model=Path("/nonexistent/m")),
            ("--model", "/nonexistent/m", "no such directory"),
        ),
        Case("execute --model a run directory", "execute", run_dir_model, (), code=0),
        Case("execute: the model's own configuration", "execute", model_config, (), code=0),
        Case(
            "execute --model of another problem",
            "execute",
            execute(*one, "--set", "problem.N=12", small=False),
            ("trained for another", "problem.N: 10 -> 12"),
        ),
        Case(
            "execute --model: params.npz edited",
            "execute",
            tampered,
            ("params.npz", "does not match", "content hash"),
        ),
        Case(
            "execute --pairs and --start/--goal",
            "execute",
            execute(*one, pairs=rows + "0,-1,0.3,-1.5\n"),
            ("--pairs", "--start", "not both"),
        ),
        Case("execute without moves", "execute", execute(), ("--pairs", "--start", "--goal")),
        Case(
            "execute --start without --goal", "execute", execute("--start", "0", "-1"), ("--goal",)
        ),
        *move_cases("execute", "execute", execute),
        Case(
            "execute --controller foo",
            "execute",
            execute(*one, "--controller", "foo"),
            ("--controller", "foo", "replan, open_loop, stepwise"),
        ),
        Case(
            "execute --out x.csv",
            "execute",
            lambda d: nothing_written(
                d,
                pkm(
                    "execute",
                    "--model",
                    str(p.base / "model"),
                    *one,
                    *SMALL,
                    "--out",
                    str(d / "x.csv"),
                ),
            ),
            ("--out", "x.csv", ".parquet"),
        ),
        Case(
            "execute --out existing directory",
            "execute",
            lambda d: (
                (d / "x.parquet").mkdir()
                or pkm(
                    "execute",
                    "--model",
                    str(p.base / "model"),
                    *one,
                    *SMALL,
                    "--out",
                    str(d / "x.parquet"),
                )
            ),
            ("--out", "x.parquet", "directory"),
        ),
    ]


def machine_cases(p: Probe) -> list[Case]:
    """The other machines (SPEC §12 five-bar, the Stewart platform) through ``pkm plan`` and
    their run directories read with the default (biglide) configuration."""
    stewart_cols = "x0,y0,z0,phi0,theta0,psi0,xT,yT,zT,phiT,thetaT,psiT\n"

    def pairs_plan(text: str, *args: str, command: str = "plan") -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            (d / "p.csv").write_text(text)
            extra = (
                ["--run-dir", str(d / "run")]
                if command == "generate"
                else ["--out", str(d / "run" / "x.parquet")]
            )
            return nothing_written(
                d / "run", pkm(command, "--pairs", str(d / "p.csv"), *args, *extra)
            )

        return run

    def read_with_biglide(kind: str, stage: str) -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            src = p.other_run(kind)
            run_dir = d / "run"
            shutil.copytree(src, run_dir)
            before = sorted(q.relative_to(run_dir) for q in run_dir.rglob("*"))
            r = pkm(stage, "--run-dir", str(run_dir), "--set", "problem.N=5")
            after = sorted(q.relative_to(run_dir) for q in run_dir.rglob("*"))
            new = [str(q) for q in after if q not in before and not q.name.startswith(".")]
            if r.code and new:  # the stages' lock files (.NAME.lock) are not artifacts
                r.problem = f"wrote {new}"
            return r

        return run

    return [
        Case(
            "--set machine.kind=foo",
            "machine",
            lambda d: pkm("plan", "--set", "machine.kind=foo"),
            ("machine.kind", "foo", "biglide, five_bar, stewart"),
        ),
        Case(
            "--set machine.kind=five_bar, a biglide key",
            "machine",
            lambda d: pkm("plan", "--set", "machine.kind=five_bar", "--set", "machine.r=0.5"),
            ("machine.r", "five_bar", "allowed"),
        ),
        Case(
            "five-bar --start in the singular zone",
            "machine",
            lambda d: pkm("plan", *FIVE_BAR, "--start", "0", "0.05", "--goal", "0.3", "0.5"),
            ("start = (0.0, 0.05)", "singular zone", "assembly mode"),
        ),
        Case(
            "five-bar --goal beyond kappa_max",
            "machine",
            lambda d: pkm("plan", *FIVE_BAR, "--start", "0.3", "0.5", "--goal", "0", "0.45"),
            ("goal = (0.0, 0.45)", "singular zone", "limits.kappa_max"),
        ),
        Case(
            "five-bar --start outside the box",
            "machine",
            lambda d: pkm("plan", *FIVE_BAR, "--start", "0", "1.5", "--goal", "0.3", "0.5"),
            ("start = (0.0, 1.5)", "outside the workspace"),
        ),
        Case(
            "five-bar --passage in the singular zone",
            "machine",
            lambda d: pkm("plan", *FIVE_BAR, "--passage", "0", "0.05"),
            ("passage 1 = (0.0, 0.05)", "singular zone"),
        ),
        Case(
            "five-bar plan --pairs singular row",
            "machine",
            pairs_plan("x0,y0,xT,yT\n0.3,0.5,-0.3,0.5\n0,0.05,0.3,0.5\n", *FIVE_BAR),
            ("--pairs", "row 2", "start", "singular zone", "assembly mode"),
        ),
        Case(
            "five-bar generate --pairs singular row",
            "machine",
            pairs_plan("x0,y0,xT,yT\n0,0.05,0.3,0.5\n", *FIVE_BAR, command="generate"),
            ("--pairs", "row 1", "start", "singular zone", "assembly mode"),
        ),
        Case(
            "five-bar workspace beyond reach",
            "machine",
            lambda d: pkm("plan", *FIVE_BAR, "--set", "workspace.y_max=5"),
            ("y in [-0.3, 5.0]", "not reachable", "out of the five-bar's reach", "l1 + l2"),
        ),
        Case(
            "stewart --start X Y",
            "machine",
            lambda d: pkm("plan", *STEWART, "--start", "0", "0"),
            ("--start", "expected 6 numbers"),
        ),
        Case(
            "stewart --passage outside the box",
            "machine",
            lambda d: pkm("plan", *STEWART, "--passage", "0 0 2.5 0 0 0"),
            (
                "passage 1 = (0.0, 0.0, 2.5, 0.0, 0.0, 0.0)",
                "outside the workspace",
                "z in [1.9, 2.1]",
            ),
        ),
        Case(
            "stewart --passage of 2 numbers",
            "machine",
            lambda d: pkm("plan", *STEWART, "--passage", "0", "0"),
            ("--passage", "6 numbers"),
        ),
        Case(
            "stewart --pairs pose outside the box",
            "machine",
            pairs_plan(stewart_cols + "0,0,2.5,0,0,0,0.1,0.1,2,0,0,0\n", *STEWART),
            ("row 1, column z0", "2.5", "outside the workspace", "[1.9, 2.1]"),
        ),
        Case(
            "stewart --pairs of a planar machine",
            "machine",
            pairs_plan("x0,y0,xT,yT\n0,0,0.1,0.1\n", *STEWART),
            ("missing column(s)", "z0"),
        ),
        Case(
            "stewart box beyond the tilt limit",
            "machine",
            lambda d: pkm(
                "plan",
                *STEWART,
                "--set",
                "workspace.phi_min=-0.5",
                "--set",
                "workspace.phi_max=0.5",
            ),
            ("workspace", "tilt", "machine.tilt_max"),
        ),
        Case(
            "stewart legs out of stroke (l_max)",
            "machine",
            lambda d: pkm("plan", *STEWART, "--set", "machine.l_max=3.6"),
            ("leg", "machine.l_max = 3.6", "stroke"),
        ),
        Case(
            "stewart legs out of stroke (z box)",
            "machine",
            lambda d: pkm("plan", *STEWART, "--set", "workspace.z_min=0.5"),
            ("z in [0.5, 2.1]", "pose X = (-0.25, -0.25, 0.5,", "leg", "stroke", "machine.l_min"),
        ),
        Case(
            "five-bar run dir: cluster with biglide config",
            "machine",
            read_with_biglide("five_bar", "cluster"),
            ("generated for another problem", "machine.kind: five_bar -> biglide", "--force"),
        ),
        Case(
            "stewart run dir: cluster with biglide config",
            "machine",
            read_with_biglide("stewart", "cluster"),
            ("generated for another problem", "machine.kind: stewart -> biglide", "--force"),
        ),
        Case(
            "stewart run dir: generate with biglide config",
            "machine",
            read_with_biglide("stewart", "generate"),
            ("different configuration", "machine.kind: stewart -> biglide", "--force"),
        ),
    ]


# --- faults --------------------------------------------------------------------------------------


def fault_cases(p: Probe) -> list[Case]:
    def concurrent(d: Path) -> Outcome:
        run = d / "run"
        first = subprocess.Popen(
            [PKM, "generate", "--run-dir", str(run), *SLOW, "--jobs", "1"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            wait_for_lock(run / ".dataset.lock")
            second = pkm("generate", "--run-dir", str(run), *SLOW, "--seed", "5", "--force")
            if f"PID {first.pid}" not in second.err:
                second.problem = "the refusal does not name the holder's PID"
            waited = pkm(
                "generate", "--run-dir", str(run), *SLOW, "--seed", "5", "--force", "--wait"
            )
            first.wait(timeout=300)
            if first.returncode != 0 or waited.code != 0:
                second.problem = f"first exit {first.returncode}, --wait exit {waited.code}"
            check = python(
                "from pkmpipe.artifacts import check_upstream\nimport pyarrow.parquet as pq\n"
                f"m = check_upstream({str(run)!r}, 'dataset', 'pkm generate')\n"
                "assert m['seed'] == 5, m['seed']\n"
                f"t = pq.read_table({str(run / 'dataset' / 'trajectories.parquet')!r})\n"
                f"s = pq.read_table({str(run / 'dataset' / 'samples.parquet')!r})\n"
                "assert t.schema.metadata[b'pkmpipe.seed'] == s.schema.metadata[b'pkmpipe.seed']"
                " == b'5'\n"
            )
            if check.code:
                second.problem = f"mixed data set: {check.err.strip().splitlines()[-1]}"
            return second
        finally:
            first.kill()
            first.wait()

    def orphans(backend: str) -> Callable[[Path], Outcome]:
        def run(d: Path) -> Outcome:
            args = [
                PKM,
                "generate",
                "--run-dir",
                str(d / "run"),
                *SLOW,
                "--set",
                "dataset.n_trajectories=12",
                "--jobs",
                "2",
                "--backend",
                backend,
            ]
            proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            deadline = time.monotonic() + 120
            kids: list[int] = []
            while time.monotonic() < deadline and len(kids) < 2:
                time.sleep(0.2)
                kids = descendants(proc.pid)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            # dask's workers (behind their nannies) may take seconds to go on a loaded machine
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and any(alive_pid(k) for k in kids):
                time.sleep(0.5)
            alive = [k for k in kids if alive_pid(k)]
            for k in alive:
                os.kill(k, signal.SIGKILL)
            out = Outcome(0, "", f"{len(kids)} worker processes, {len(alive)} left after SIGKILL")
            if len(kids) < 2:
                out.problem = "no workers were seen"
            elif alive:
                out.problem = f"{len(alive)} of {len(kids)} workers outlived their parent"
            return out

        return run

    def sigterm(d: Path) -> Outcome:
        proc = subprocess.Popen(
            [PKM, "generate", "--run-dir", str(d / "run"), *SLOW, "--jobs", "1"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_for_lock(d / "run" / ".dataset.lock")
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
        return Outcome(proc.returncode, out, err)

    def kill_train(d: Path) -> Outcome:
        rng = random.Random(14)
        run = p.copy_base()
        verdicts: list[str] = []
        for i in range(6):
            epochs = 2 + i % 2  # alternate so that the old model differs from the new
            proc = subprocess.Popen(
                [
                    PKM,
                    "train",
                    "--run-dir",
                    str(run),
                    *SMALL,
                    "--set",
                    f"train.epochs={epochs}",
                    "--force",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            time.sleep(rng.uniform(0.5, 4.0))
            proc.kill()
            proc.wait()
            r = python(
                "from pkmpipe import OnlinePlanner\nfrom pkmpipe.exceptions import "
                "ArtifactError\ntry:\n"
                f"    p = OnlinePlanner.load({str(run / 'model')!r})\n"
                "    print('loaded', p.metadata['train']['epochs'])\n"
                "except ArtifactError as e:\n    print('refused', e)\n"
            )
            verdicts.append(r.out.strip().split(" ")[0] if r.code == 0 else "traceback")
        out = Outcome(0, "", ", ".join(verdicts))
        if "traceback" in verdicts:
            out.problem = "load raised something else than ArtifactError"
        return out

    def sigint(d: Path) -> Outcome:
        # as from a terminal: a probe started in the background (`cmd &`) ignores SIGINT, and
        # its children would inherit that
        proc = subprocess.Popen(
            [PKM, "generate", "--run-dir", str(d / "run"), *SLOW, "--jobs", "1"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=_default_sigint,
        )
        wait_for_lock(d / "run" / ".dataset.lock")
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        r = Outcome(proc.returncode, out, err)
        if (d / "run" / "dataset" / "manifest.json").exists():
            r.problem = "an interrupted data set was published"
        return r

    return [
        Case(
            "SIGINT (Ctrl-C) generate",
            "fault",
            sigint,
            ("interrupted", "run the command again"),
            code=130,
        ),
        Case(
            "two generate writers, one with --force",
            "fault",
            concurrent,
            ("being written by `pkm generate` (PID", "--wait"),
        ),
        Case("SIGKILL generate (loky): workers exit", "fault", orphans("loky"), (), code=0),
        Case("SIGKILL generate (dask): workers exit", "fault", orphans("dask"), (), code=0),
        Case(
            "SIGTERM generate", "fault", sigterm, ("interrupted", "run the command again"), code=130
        ),
        Case("SIGKILL train at random points, then load", "fault", kill_train, (), code=0),
    ]


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    found, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            found.append(c)
            todo.append(c)
    return found


def alive_pid(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_for_lock(path: Path, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file() and path.read_text().strip():
            return
        time.sleep(0.05)
    raise SystemExit(f"{path} never held")


class full_disk:
    """A 256 KiB tmpfs under ``d`` filled to ``keep`` free bytes (root only); ``None`` if not."""

    def __init__(self, d: Path, keep: int = 2_000) -> None:
        self.mount = d / "full"
        self.keep = keep
        self.ok = False

    def __enter__(self) -> Path | None:
        self.mount.mkdir()
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(self.mount)],
            capture_output=True,
        )
        if r.returncode:
            return None
        self.ok = True
        free = shutil.disk_usage(self.mount).free
        (self.mount / "filler").write_bytes(b"\0" * max(free - self.keep, 0))
        return self.mount

    def __exit__(self, *exc: object) -> None:
        if self.ok:
            subprocess.run(["umount", str(self.mount)], check=False)


# --- verdicts ------------------------------------------------------------------------------------


def judge(case: Case, r: Outcome) -> str:
    text = r.err + r.out
    if r.skipped:
        return "skipped"
    if "Traceback" in text:
        return "traceback"
    if r.problem:
        return "wrong"
    if case.code != 0 and r.code == 0:
        return "silent"
    if r.code != case.code:
        return "wrong"
    if case.code == 0:
        return "ok"
    lines = [ln for ln in r.err.strip().splitlines() if ln.strip()]
    message = " ".join(lines).lower()
    if not all(f.lower() in message for f in case.expect):
        return "vague"
    if case.code == 1 and (len(lines) != 1 or len(lines[0]) > MAX_MESSAGE):
        return "vague"
    return "ok"


def message_of(r: Outcome) -> str:
    if r.skipped:
        return r.skipped
    lines = [ln.strip() for ln in (r.err or r.out).strip().splitlines() if ln.strip()]
    text = lines[-1] if lines and "Traceback" in r.err else " ".join(lines[:3])
    if r.problem:
        text = f"{r.problem} | {text}"
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="run the cases whose name or class holds this text")
    parser.add_argument("--keep", action="store_true", help="keep the temporary folder")
    parser.add_argument("--width", type=int, default=110, help="message column width")
    args = parser.parse_args(argv)
    root = Path(tempfile.mkdtemp(prefix="pkm-probe-"))
    root.chmod(0o755)
    probe = Probe(root)
    t0 = time.perf_counter()
    probe.build_base()
    cases = [
        *config_cases(),
        *plan_cases(probe),
        *pairs_cases(probe),
        *generate_cases(probe),
        *stage_cases(probe),
        *model_cases(probe),
        *online_cases(probe),
        *execute_cases(probe),
        *machine_cases(probe),
        *fault_cases(probe),
    ]
    if args.only:
        cases = [c for c in cases if args.only in c.name or args.only == c.kind]
    print(f"{'case':<48} {'kind':<8} {'exit':>4} {'tb':<3} {'verdict':<9} message")
    counts: dict[str, int] = {}
    for case in cases:
        try:
            r = case.run(probe.fresh(case.kind))
        except subprocess.TimeoutExpired:
            r = Outcome(-1, "", "", problem="timed out")
        case.result, case.verdict = r, judge(case, r)
        counts[case.verdict] = counts.get(case.verdict, 0) + 1
        tb = "yes" if "Traceback" in r.err + r.out else "no"
        print(
            f"{case.name[:48]:<48} {case.kind:<8} {r.code:>4} {tb:<3} {case.verdict:<9} "
            f"{message_of(r)[: args.width]}",
            flush=True,
        )
    print(
        f"\n{len(cases)} cases in {time.perf_counter() - t0:.0f} s: "
        + ", ".join(f"{n} {v}" for v, n in sorted(counts.items()))
    )
    kinds = sorted({c.kind for c in cases})
    print("classes: " + ", ".join(f"{k} ({sum(c.kind == k for c in cases)})" for k in kinds))
    if args.keep:
        print(f"kept {root}")
    else:
        shutil.rmtree(root, ignore_errors=True)
    return 1 if any(v in counts for v in ("traceback", "silent", "wrong")) else 0


if __name__ == "__main__":
    raise SystemExit(main())
