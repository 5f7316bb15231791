"""Random junk through ``--set`` and ``--pairs`` (hypothesis): never a traceback.

Property: for any override the configuration refuses, and any pairs file the reader refuses,
``pkm generate`` ends with one ``error:`` line and exit code 1, and writes nothing: no run
directory, no lock file. The library must refuse with its own error kinds only
(:class:`ConfigError`, :class:`DataError`): any other exception fails the test.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cli.main import app
from pkmpipe.config import Config, load_config
from pkmpipe.dataset.pairs import read_pairs
from pkmpipe.exceptions import ConfigError, DataError

runner = CliRunner()
KEYS = [
    f"{f.name}.{g.name}"
    for f in dataclasses.fields(Config)
    for g in dataclasses.fields(getattr(Config(), f.name))
]
TOKENS = st.one_of(
    st.text(max_size=24),
    st.integers().map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(
        [
            "inf",
            "-inf",
            "nan",
            "true",
            "[1,",
            "{",
            "'x'",
            '"',
            "[]",
            "[[1]]",
            "9" * 5000,
            "-" + "9" * 4000,
            "1e999",
            "0x10",
            "1_000",
            "\x00",
            "é",
        ]
    ),
    st.lists(st.integers(min_value=-(10**30), max_value=10**30), max_size=4).map(str),
)
OVERRIDES = st.one_of(
    st.text(max_size=40),
    st.builds(lambda key, value: f"{key}={value}", st.sampled_from(KEYS), TOKENS),
    st.builds(lambda key, value: f"{key}={value}", st.text(max_size=12), TOKENS),
)
SETTINGS = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)


def assert_refused_cleanly(result: object, run_dir: Path) -> None:
    assert isinstance(result.exception, SystemExit), result.exception  # type: ignore[attr-defined]
    assert result.exit_code == 1, result.output  # type: ignore[attr-defined]
    err = result.stderr  # type: ignore[attr-defined]
    assert err.startswith("error: "), err
    assert err.count("\n") == 1, err
    assert "Traceback" not in result.output  # type: ignore[attr-defined]
    assert not run_dir.exists(), sorted(run_dir.rglob("*"))
    assert not any(run_dir.parent.glob(".*.lock"))


@SETTINGS
@given(st.lists(OVERRIDES, min_size=1, max_size=3))
def test_junk_overrides_never_give_a_traceback_nor_a_file(items: list[str]) -> None:
    try:
        load_config(None, items)
    except ConfigError:
        pass
    else:
        assume(False)  # a valid configuration: nothing to refuse
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        args = ["generate", "--run-dir", str(run_dir), *[a for i in items for a in ("--set", i)]]
        assert_refused_cleanly(runner.invoke(app, args), run_dir)


CELLS = st.one_of(TOKENS, st.floats(-2, 2).map(str), st.just(""))
ROWS = st.lists(st.lists(CELLS, min_size=0, max_size=6), max_size=5)
HEADERS = st.one_of(
    st.just("x0,y0,xT,yT"), st.just("x0,y0,xT"), st.just("yT,xT,y0,x0,extra"), st.text(max_size=20)
)


@SETTINGS
@given(HEADERS, ROWS, st.booleans())
def test_junk_pairs_never_give_a_traceback_nor_a_file(
    header: str, rows: list[list[str]], parquet_suffix: bool
) -> None:
    text = "\n".join([header, *(",".join(r) for r in rows)]) + "\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / ("pairs.parquet" if parquet_suffix else "pairs.csv")
        path.write_bytes(text.encode("utf-8", errors="surrogatepass"))
        try:
            read_pairs(path, Config().workspace, Config().dataset.min_distance)
        except DataError:
            pass
        else:
            assume(False)  # valid pairs: they would be planned
        run_dir = Path(tmp) / "run"
        result = runner.invoke(app, ["generate", "--pairs", str(path), "--run-dir", str(run_dir)])
        assert_refused_cleanly(result, run_dir)
