"""Shared CLI plumbing: config options, the run directory, error handling, the console."""

from __future__ import annotations

import errno
import functools
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Protocol, TypeVar

import typer
from rich.console import Console, ConsoleDimensions
from rich.markup import escape
from rich.progress import Progress, ProgressColumn
from rich.table import Table

from pkmpipe.config import MAX_SEED, Config, load_config
from pkmpipe.exceptions import PkmpipeError, shown

if TYPE_CHECKING:
    import numpy as np

#: The consoles' width where neither a terminal nor ``COLUMNS`` gives one (a pipe, a file, a CI
#: log), instead of rich's 80: the benchmarks' width.
PIPED_WIDTH = 160


def _terminal_found() -> bool:
    """Whether standard input, output or error is a terminal that reports its width (where
    rich reads the console's width)."""
    for fd in (0, 1, 2):
        try:
            if os.get_terminal_size(fd).columns > 0:
                return True
        except (OSError, ValueError):
            continue
    return False


class _Console(Console):
    """A rich console :data:`PIPED_WIDTH` wide where rich would fall back to 80 columns for
    want of a terminal and of ``COLUMNS``; a width given, ``COLUMNS`` and a terminal's width
    still rule. Decided at each use: the test runner swaps the streams."""

    @property
    def size(self) -> ConsoleDimensions:
        size = super().size
        if self._width is not None or self.is_dumb_terminal:
            return size
        if os.environ.get("COLUMNS", "").isdigit() or _terminal_found():
            return size
        return ConsoleDimensions(PIPED_WIDTH, size.height)

    @size.setter
    def size(self, new_size: tuple[int, int]) -> None:
        Console.size.fset(self, new_size)  # type: ignore[attr-defined]


console: Console = _Console()
err_console: Console = _Console(stderr=True)

ConfigOption = Annotated[
    Path | None,
    typer.Option(
        "--config", help="TOML configuration file (see `pkm config`).", show_default=False
    ),
]
SetOption = Annotated[
    list[str] | None,
    typer.Option(
        "--set",
        help="Override one key, e.g. --set limits.T_max=8 (repeatable).",
        show_default=False,
    ),
]
RunDirOption = Annotated[
    Path, typer.Option("--run-dir", help="Folder of the pipeline's artifacts.")
]
DEFAULT_RUN_DIR = Path("data")
WaitOption = Annotated[
    bool,
    typer.Option(
        "--wait",
        help="If another process is writing this stage or one it reads, "
        "wait for it to finish instead of refusing.",
    ),
]

F = TypeVar("F", bound=Callable[..., Any])


def force_option(folder: str) -> Any:
    """The ``--force`` option of the stage that writes ``DIR/folder``."""
    return typer.Option("--force", help=f"Rebuild even if DIR/{folder} is up to date.")


def print_table(table: Table, keys: int = 1) -> None:
    """Print ``table`` laid out to the console's width (:func:`cli.layout.fit`: wrapped, or
    transposed with its first ``keys`` columns naming the columns)."""
    from cli.layout import fit

    for t in fit(console, table, keys):
        console.print(t)


class StageResult(Protocol):
    """What every stage's result tells the command line (``pkm cluster``, ``train``,
    ``evaluate``)."""

    @property
    def directory(self) -> Path: ...
    @property
    def skipped(self) -> bool: ...
    @property
    def reasons(self) -> tuple[str, ...]: ...
    @property
    def seconds(self) -> float: ...


def print_outcome(result: StageResult, timed: bool = False) -> None:
    """``DIR/stage: up to date (use --force to rebuild)``, or ``built (why)``, with ``timed``
    followed by the stage's seconds."""
    if result.skipped:
        console.print(f"{result.directory}: up to date (use --force to rebuild)")
    else:
        took = f" in {result.seconds:.1f} s" if timed else ""
        console.print(f"{result.directory}: built ({'; '.join(result.reasons)}){took}")


class StageProgress:
    """A rich progress bar of one task that appears at its first :meth:`update` (a stage found
    up to date shows none) and stops where the ``with`` block ends."""

    def __init__(
        self,
        *columns: ProgressColumn | str,
        transient: bool,
        description: str,
        total: float | None,
        **fields: Any,
    ) -> None:
        self.progress = Progress(*columns, console=console, transient=transient)
        self.task = self.progress.add_task(description, total=total, **fields)

    def update(self, **fields: Any) -> None:
        """Start the bar if need be and update its task (:meth:`rich.progress.Progress.update`)."""
        if not self.progress.live.is_started:
            self.progress.start()
        self.progress.update(self.task, **fields)

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self.progress.live.is_started:
            self.progress.stop()


def seed_value(text: str) -> int:
    """A seed option's integer (the ``parser`` of ``--seed``): refused at parsing, with the
    allowed range, when it is not an integer or has more digits than any allowed seed (the
    range itself is the configuration's check, :data:`pkmpipe.config.MAX_SEED`)."""
    text = str(text).strip()
    allowed = "seeds are integers in [0, 2**63 - 1]"
    digits = text.lstrip("+-")
    if not digits.isdigit():
        raise typer.BadParameter(f"{shown(text)} is not an integer; {allowed}")
    if len(digits) > len(str(MAX_SEED)):
        raise typer.BadParameter(f"an integer of {len(digits)} digits; {allowed}")
    return int(text)


def config_from(config_path: Path | None, overrides: list[str] | None) -> Config:
    """The configuration of a command: defaults, then ``--config``, then ``--set`` overrides."""
    return load_config(config_path, overrides or [])


def fail(message: str, code: int = 1) -> typer.Exit:
    """Print a one-line error on stderr and return the exit to raise."""
    # one line even where a message quotes another library's multi-line text
    message = re.sub(r"\s*[\r\n]+\s*", " ", message.strip())
    # escape: messages quote user values, which may look like rich markup ("[/x]", "[bold]")
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(code=code)


def user_errors(func: F) -> F:
    """Turn a :class:`PkmpipeError`, a filesystem error (:func:`os_error_message`) or an
    exhausted memory into a one-line message and exit code 1 (no traceback)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except PkmpipeError as e:
            raise fail(str(e)) from None
        except OSError as e:
            raise fail(os_error_message(e)) from None
        except MemoryError:
            raise fail(
                "out of memory: lower problem.N, solver.batch_size, --jobs or the data set's size"
            ) from None
        except KeyboardInterrupt:
            raise fail(
                "interrupted; finished work is kept, run the command again to resume", code=130
            ) from None

    return wrapper  # type: ignore[return-value]


#: What an ``errno`` means for the path it names, in a user's words.
_ERRNO_TEXT = {
    errno.ENOTDIR: "a part of this path is a file, not a directory",
    errno.EISDIR: "is a directory; a file is expected here",
    errno.EEXIST: "already exists and is not a directory",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "the filesystem is read-only",
    errno.ENOSPC: "no space left on the device (disk full)",
    errno.EDQUOT: "disk quota exceeded",
    errno.ENOENT: "no such file or directory",
    errno.ENAMETOOLONG: "file name too long",
    errno.ELOOP: "too many levels of symbolic links",
    errno.EMFILE: "too many open files",
    errno.EIO: "input/output error (a failing disk or network filesystem?)",
}


def os_error_message(e: OSError) -> str:
    """One line for a filesystem error: the path(s) it names and what went wrong."""
    text = _ERRNO_TEXT.get(e.errno or -1) or e.strerror or str(e)
    paths = [str(p) for p in (e.filename, e.filename2) if p is not None]
    if not paths:
        return f"{text} ({type(e).__name__})"
    return f"{' -> '.join(paths)}: {text}"


def output_file(path: Path | None, option: str, suffixes: tuple[str, ...]) -> Path | None:
    """Check an output file option before any work: its extension is one of ``suffixes``
    (the format written), it is not a directory and its folder is not a file."""
    if path is None:
        return None
    if path.suffix.lower() not in suffixes:
        raise fail(
            f"{option} {path}: the file is written as {suffixes[0][1:].upper()}; "
            f"name it with the extension {' or '.join(suffixes)}"
        )
    if path.is_dir():
        raise fail(f"{option} {path}: is a directory; give a file name")
    parent = next((p for p in path.parents if p.exists()), None)
    if parent is not None and not parent.is_dir():
        raise fail(f"{option} {path}: {parent} is a file, not a directory")
    return path


#: The options that take a pose: as many numbers as the machine has task coordinates.
POSE_OPTIONS = ("--start", "--goal", "--passage")


def join_poses(args: list[str], options: tuple[str, ...] = POSE_OPTIONS) -> list[str]:
    """``args`` with the numbers after a pose option joined into one token: ``--start 0 -1``
    becomes ``--start "0 -1"`` (also ``--start=0 -1``), so that a pose takes as many numbers as
    the machine's task coordinates (click's options take a fixed number of tokens, and a
    negative number would otherwise look like an option). A lone number, a value already holding
    them all, and everything after ``--`` are left as they are."""
    out: list[str] = []
    i = 0
    while i < len(args):
        arg = args[i]
        if arg == "--":
            out += args[i:]
            break
        name, eq, first = arg.partition("=")
        if name in options:
            j = i + 1
            head = [first] if eq else []
            if eq and not _number(first):
                out.append(arg)
                i += 1
                continue
            while j < len(args) and _number(args[j]):
                j += 1
            numbers = head + args[i + 1 : j]
            if len(numbers) >= 2:
                out += [f"{name}={' '.join(numbers)}"] if eq else [name, " ".join(numbers)]
                i = j
                continue
        out.append(arg)
        i += 1
    return out


def _number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def parse_pose(option: str, text: str, d: int) -> tuple[float, ...]:
    """A pose of ``d`` numbers, separated by spaces or commas; a one-line error naming
    ``option`` otherwise."""
    parts = text.replace(",", " ").split()
    what = (
        "two numbers X Y (m), e.g. --passage 0.1 -1.2"
        if d == 2
        else f"{d} numbers, the task coordinates"
    )
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise fail(f"{option} {text!r}: expected {what}") from None
    if len(values) != d:
        raise fail(f"{option} {text!r}: expected {what}")
    return values


def pose_option(help: str) -> Any:
    """A pose option (``--start``, ``--goal``, ``--passage``): text that :func:`parse_pose`
    reads, shown as ``X Y`` in the help."""
    return typer.Option(help=help, metavar="X Y", show_default=False)


def print_written(*paths: Path | None) -> None:
    """``wrote PATH`` for each file an option asked for (``None``: not asked)."""
    for path in paths:
        if path is not None:
            console.print(f"wrote {path}")


class PoseCommand(typer.core.TyperCommand):
    """A command whose pose options (:data:`POSE_OPTIONS`) take the machine's task coordinates,
    written as separate numbers (``--start 0 0 2 0 0 0.1``) or one token (:func:`join_poses`)."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        return super().parse_args(ctx, join_poses(args))


def model_folder(path: Path, option: str = "--model") -> Path:
    """The trained model folder ``option`` names, checked before any work: ``path`` itself, or
    ``path/model`` when ``path`` is a run directory (the layout of `pkm train`)."""
    from pkmpipe.run_layout import MODEL, PLANNER_FILES

    if not path.exists():
        raise fail(
            f"{option} {path}: no such directory; give the model folder of `pkm train` "
            f"(RUN_DIR/{MODEL}) or its run directory"
        )
    if not path.is_dir():
        raise fail(
            f"{option} {path}: is a file; give the model folder of `pkm train` "
            f"(RUN_DIR/{MODEL}) or its run directory"
        )
    if not any((path / f).exists() for f in PLANNER_FILES) and (path / MODEL).is_dir():
        return path / MODEL
    return path


def user_moves(
    cfg: Config,
    pairs: Path | None,
    start: Sequence[float] | None,
    goal: Sequence[float] | None,
    distinct: bool,
) -> np.ndarray:
    """The moves a user asks for, ``(B, 2 d)``, checked before any planning: the rows of
    ``pairs``, or the one move ``start`` -> ``goal`` (default: the reference move), every end
    inside the box and admissible; with ``distinct`` (a learned planner), no start equal to its
    goal. A bad row or pose is a :class:`ConfigError` / :class:`DataError` naming it."""
    import numpy as np

    from pkmpipe.dataset.pairs import admissible_ends, read_pairs
    from pkmpipe.ocp.cases import reference_cases
    from pkmpipe.ocp.problem import check_pose

    if pairs is not None:
        return read_pairs(
            pairs,
            cfg.workspace,
            units=cfg.machine.task_units,
            admissible=admissible_ends(cfg),
            distinct=distinct,
        )
    ref = reference_cases(cfg)
    s = check_pose(cfg, "start", ref.start if start is None else start)
    g = check_pose(cfg, "goal", ref.goal if goal is None else goal)
    if distinct and s == g:
        raise fail(
            f"start = goal = {s}: the start and goal coincide; a move needs two distinct poses"
        )
    return np.asarray([[*s, *g]], dtype=np.float64)
