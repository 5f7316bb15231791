"""The CLI edge (cli/common.py): filesystem errors as one line naming the path, output files.

One test per kind of filesystem fault: a run-dir that is a file or lies under a file, a
folder one may not write, a full disk, a directory where a file must go. Each goes through
the real command and must end in one ``error:`` line, exit code 1, no traceback.
"""

from __future__ import annotations

import errno
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cli_checks import one_line_error
from typer.testing import CliRunner

from cli.common import os_error_message, output_file
from cli.main import app

runner = CliRunner()
FAST = [
    "--set",
    "problem.N=6",
    "--set",
    "solver.max_outer=2",
    "--set",
    "solver.max_inner=10",
    "--set",
    "solver.batch_size=2",
    "--set",
    "dataset.n_trajectories=4",
]


@pytest.mark.parametrize(
    ("error", "text"),
    [
        (
            NotADirectoryError(errno.ENOTDIR, "Not a directory", "/a/f/x"),
            "/a/f/x: a part of this path is a file, not a directory",
        ),
        (
            IsADirectoryError(errno.EISDIR, "Is a directory", "/a/d"),
            "/a/d: is a directory; a file is expected here",
        ),
        (PermissionError(errno.EACCES, "Permission denied", "/ro/x"), "/ro/x: permission denied"),
        (
            OSError(errno.ENOSPC, "No space left on device", "/full/x"),
            "/full/x: no space left on the device (disk full)",
        ),
        (
            FileExistsError(errno.EEXIST, "File exists", "/a/f"),
            "/a/f: already exists and is not a directory",
        ),
        (
            OSError(errno.EXDEV, "Invalid cross-device link", "/a", None, "/b"),
            "/a -> /b: Invalid cross-device link",
        ),
        (
            OSError(errno.ENOSPC, "No space left on device"),
            "no space left on the device (disk full) (OSError)",
        ),
    ],
)
def test_os_error_message_names_the_path_and_the_reason(error: OSError, text: str) -> None:
    assert os_error_message(error) == text


def test_a_run_dir_that_is_a_file_or_lies_under_one(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    one_line_error(
        runner.invoke(app, ["generate", "--run-dir", str(tmp_path / "f"), *FAST]),
        f"{tmp_path / 'f'}: already exists and is not a directory",
    )
    one_line_error(
        runner.invoke(app, ["generate", "--run-dir", str(tmp_path / "f" / "run"), *FAST]),
        f"{tmp_path / 'f' / 'run'}: a part of this path is a file, not a directory",
    )
    one_line_error(
        runner.invoke(app, ["cluster", "--run-dir", str(tmp_path / "f")]),
        f"{tmp_path / 'f'} is a file, not a run directory",
    )
    assert (tmp_path / "f").read_text() == "x"


def _unprivileged() -> list[str] | None:
    """A prefix that runs a command without root's override of permissions, or ``None`` where
    there is none, or where the unprivileged user cannot run this checkout's interpreter and
    code (a checkout in a folder only root may enter)."""
    if os.geteuid() != 0:
        return []
    if shutil.which("setpriv") is None:
        return None
    prefix = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"]
    try:
        probe = subprocess.run(
            [*prefix, sys.executable, "-c", "import cli.main"],
            capture_output=True,
            timeout=120,
            cwd=Path(__file__).parents[1],
        )
    except OSError:
        return None
    return prefix if probe.returncode == 0 else None


def test_permission_denied_names_the_path(tmp_path: Path) -> None:
    prefix = _unprivileged()
    if prefix is None:
        pytest.skip("no unprivileged user that can run this checkout: permissions cannot deny")
    tmp_path.chmod(0o755)
    ro = tmp_path / "ro"
    ro.mkdir(mode=0o555)
    ro.chmod(0o555)
    code = "from cli.main import main; main()"
    proc = subprocess.run(
        [*prefix, sys.executable, "-c", code, "generate", "--run-dir", str(ro / "run"), *FAST],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).parents[1],
        env={**os.environ, "MPLCONFIGDIR": str(tmp_path)},
    )
    assert proc.returncode == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr == f"error: {ro / 'run'}: permission denied\n"
    assert list(ro.iterdir()) == []


def test_a_full_disk_names_the_file_and_leaves_no_partial_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from pkmpipe import artifacts

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(artifacts.os, "fsync", full)
    out = tmp_path / "plan.parquet"
    one_line_error(
        runner.invoke(app, ["plan", "--out", str(out), "--set", "problem.N=10"]),
        f"{out}: no space left on the device (disk full)",
    )
    assert list(tmp_path.iterdir()) == []


def test_a_directory_where_a_table_goes(tmp_path: Path) -> None:
    args = ["generate", "--run-dir", str(tmp_path), "--jobs", "1", *FAST]
    assert runner.invoke(app, args).exit_code == 0
    samples = tmp_path / "dataset" / "samples.parquet"
    samples.unlink()
    samples.mkdir()  # rebuilt from the parts, into a directory
    one_line_error(runner.invoke(app, args), f"{samples}: is a directory; a file is expected here")
    assert not (tmp_path / "dataset" / "manifest.json").exists()


def test_output_file_checks_the_extension_and_the_place(tmp_path: Path) -> None:
    assert output_file(None, "--out", (".parquet",)) is None
    assert output_file(tmp_path / "a" / "x.PARQUET", "--out", (".parquet",)) == (
        tmp_path / "a" / "x.PARQUET"
    )
    (tmp_path / "f").write_text("x")
    (tmp_path / "d.png").mkdir()
    import typer

    for path, suffixes in (
        (tmp_path / "x.csv", (".parquet",)),
        (tmp_path / "d.png", (".png",)),
        (tmp_path / "f" / "x.png", (".png",)),
    ):
        with pytest.raises(typer.Exit):
            output_file(path, "--plot", suffixes)


def test_an_unwritable_lock_names_the_run_directory(tmp_path: Path) -> None:
    """A run directory one may read but not write: the error names it (what the user gave),
    not the stage's lock file inside it."""
    prefix = _unprivileged()
    if prefix is None:
        pytest.skip("no unprivileged user that can run this checkout: permissions cannot deny")
    tmp_path.chmod(0o755)
    run = tmp_path / "run"
    (run / "dataset").mkdir(parents=True)
    for p in (run, run / "dataset"):
        p.chmod(0o555)
    code = "from cli.main import main; main()"
    proc = subprocess.run(
        [*prefix, sys.executable, "-c", code, "generate", "--run-dir", str(run), *FAST],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=Path(__file__).parents[1],
        env={**os.environ, "MPLCONFIGDIR": str(tmp_path)},
    )
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr == f"error: {run}: permission denied\n"
    assert sorted(p.name for p in run.iterdir()) == ["dataset"]


@pytest.mark.parametrize(
    ("value", "text"),
    [
        ("9" * 5000, "an integer of 5000 digits; seeds are integers in [0, 2**63 - 1]"),
        ("abc", "'abc' is not an integer; seeds are integers in [0, 2**63 - 1]"),
        ("1" * 20, "an integer of 20 digits"),
    ],
)
def test_a_seed_is_refused_at_parsing_with_the_allowed_range(
    value: str, text: str, tmp_path: Path
) -> None:
    from cli.common import seed_value

    assert seed_value(" 42 ") == 42
    res = runner.invoke(app, ["generate", "--seed", value, "--run-dir", str(tmp_path / "r")])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert "--seed" in res.stderr
    assert text in " ".join(line.strip(" │") for line in res.stderr.splitlines()), res.stderr
    assert len(res.stderr) < 1000  # not the 5000 digits echoed back
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["plan", "--bogus"], ("pkm plan", "No such option: --bogus", "pkm plan --help")),
        (["generate", "--n-trajectories", "x"], ("pkm generate", "'--n-trajectories'")),
        (["plan", "--start"], ("'--start' requires an argument",)),
        (["bogus"], ("No such command 'bogus'",)),
    ],
)
def test_a_malformed_command_line_is_one_line_naming_the_option(
    args: list[str], fragments: tuple[str, ...]
) -> None:
    """click's own usage errors (unknown option, wrong type, missing value, unknown command)
    are one `error:` line like every other user error, with click's exit code 2."""
    one_line_error(runner.invoke(app, args), *fragments, code=2)


def test_help_still_exits_zero() -> None:
    res = runner.invoke(app, ["plan", "--help"])
    assert res.exit_code == 0, res.output
    assert "Usage: pkm plan" in res.stdout
