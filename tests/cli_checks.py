"""What every command-line test checks of a refused input, one home for it: ``import
cli_checks`` (``tests/`` is on the import path, as for ``reference_slsqp``)."""

from __future__ import annotations

from click.testing import Result


def one_line_error(result: Result, *fragments: str, code: int = 1) -> str:
    """Check that a ``CliRunner`` call was refused as bad user input: exit code ``code`` (1;
    click's 2 for a malformed command line) by a
    ``SystemExit`` (no traceback), nothing on stdout, and on stderr one line that starts with
    ``error: `` and holds every fragment. Returns that line."""
    assert result.exit_code == code, (result.exit_code, result.output)
    assert isinstance(result.exception, SystemExit), result.exception
    assert result.stdout == "", result.stdout
    err = result.stderr
    assert "Traceback" not in err
    assert err.startswith("error: "), err
    assert err.endswith("\n"), err
    assert err.count("\n") == 1, err
    for fragment in fragments:
        assert fragment in err, (fragment, err)
    return err
