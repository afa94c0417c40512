"""Damaged files given to the command line (issue 24, SPEC §12): table, motion and profile files.

The options: ``--table``, ``--initial-table``, ``--motion``, ``--rig``.

Each file option gets, through the real CLI in this process (`bench.cli.main`), files a
hostile or unlucky user may hand it: random bytes, a good file truncated anywhere, a good
file in another encoding (UTF-16, Latin-1 with a non-ASCII character) and a directory. Any
that its reader refuses must end in exit 2 with one line on stderr naming the option and the
file, no traceback, and no log or other file left behind; a file the reader accepts (a
truncation can still be a valid table) is not this test's business and is skipped. A
traceback escaping `main` fails the test as it is raised.

Then the sizes and values no rig can play: a table code out of its DAC's limits, ``inf`` and
``nan`` among the codes, a motion or a ``--param`` asking for more samples than the
machine's memory holds, and an empty ``--motion``.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from bench.cli import main
from bench.motion import load_motion
from bench.motion.loader import MOTIONS_DIR
from bench.motion.motion import max_table_samples
from bench.procedures.tablefile import format_table, read_table_file
from bench.session import resolve_profile
from drivers.errors import BadValue
from drivers.profile import RigProfile

FILES = settings(max_examples=25, deadline=None, derandomize=True,
                 suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


def _good(option: str) -> bytes:
    """A file the option accepts: the demo rig's profile, a shipped motion, or a saved table of its motion."""
    profile = resolve_profile("demo")
    if option == "--rig":
        return profile.text.encode()
    if option == "--motion":
        return (MOTIONS_DIR / "vernon-6.14.toml").read_bytes()
    sampled = load_motion("demo").sample(profile.sample_interval_s, profile)
    return format_table(sampled.codes, sampled.axes, {"procedure": "test"}).encode()


def _args(option: str, path: Path, out: Path) -> list[str]:
    procedure = "learn" if option == "--initial-table" else "play"
    extra = ["--learn-cycles", "1"] if procedure == "learn" else ["--cycles", "1"]
    rig = [] if option == "--rig" else ["--rig", "demo"]
    return ["run", procedure, *rig, option, str(path), *extra, "--out", str(out), "--quiet"]


def _accepted(option: str, path: Path) -> bool:
    """Whether the option's reader takes the file (then the run would go ahead: not this test's case)."""
    try:
        if option == "--rig":
            RigProfile.load(path)
        elif option == "--motion":
            profile = resolve_profile("demo")
            load_motion(str(path)).sample(profile.sample_interval_s, profile)
        else:
            read_table_file(path, option, resolve_profile("demo"))
    except BadValue:
        return False
    return True


def _refused(option: str, path: Path, work: Path) -> str:
    """Run the CLI on ``path`` for ``option`` in ``work``; assert the clean refusal and return its line.

    The line names the file; a file that cannot be read as text of its kind at all, the
    option as well (a file that parses names the file and the key that is wrong instead).
    """
    out = work / "out" / "run.mcap"
    (work / "out").mkdir(exist_ok=True)
    before = sorted(p.name for p in work.rglob("*"))
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(_args(option, path, out))
    lines = err.getvalue().splitlines()
    assert code == 2, f"exit {code}: {err.getvalue()}"
    assert len(lines) == 1 and "Traceback" not in err.getvalue(), err.getvalue()
    assert lines[0].startswith("bench: error: ") and path.name in lines[0], lines[0]
    assert sorted(p.name for p in work.rglob("*")) == before, "a file was left behind"
    return lines[0]


@st.composite
def damaged(draw: st.DrawFn, option: str) -> tuple[str, bytes | None]:
    """``(kind, content)`` of a damaged file for ``option``; content None for a directory."""
    good = _good(option)
    kind = draw(st.sampled_from(["random", "truncated", "utf-16", "latin-1", "directory"]))
    if kind == "random":
        return kind, draw(st.binary(min_size=1, max_size=300))
    if kind == "truncated":
        return kind, good[:draw(st.integers(0, len(good) - 1))]
    if kind == "utf-16":
        return kind, good.decode().encode("utf-16")
    if kind == "latin-1":  # a comment with a non-ASCII character, written as Latin-1
        return kind, b"# r\xe9glage\n" + good
    return kind, None


@pytest.mark.parametrize("option", ["--table", "--initial-table", "--motion", "--rig"])
def test_a_damaged_file_is_one_line_exit_2_and_leaves_nothing(option, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # a default log would go to ./runs
    counter = iter(range(10**6))

    @FILES
    @given(case=damaged(option))
    def check(case):
        kind, content = case
        work = tmp_path / f"case{next(counter)}"
        work.mkdir()
        path = work / ("input.toml" if option in ("--motion", "--rig") else "input.csv")
        if content is None:
            path.mkdir()
        else:
            path.write_bytes(content)
        assume(not _accepted(option, path))
        line = _refused(option, path, work)
        if kind in ("utf-16", "latin-1", "directory"):
            assert f"{option} {path}" in line or f"{option}: got '{path}'" in line, line
        if kind in ("utf-16", "latin-1"):
            assert "UTF-8" in line, line

    check()


@pytest.fixture
def work(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("option", ["--table", "--initial-table"])
@pytest.mark.parametrize("code, expected", [("inf", "got inf, expected an integer code"), ("nan", "got nan"),
                                            ("-inf", "got -inf"),
                                            ("4096", "got 4096, expected 0..4095"),
                                            ("-1", "got -1, expected 0..4095"),
                                            ("99999999999999999999", "got 1e+20, expected an integer code")])
def test_a_table_code_no_dac_takes_is_refused_as_the_table_is_read(work, option, code, expected):
    rows = _good("--table").decode().splitlines()
    first = next(i for i, row in enumerate(rows) if not row.startswith("#"))
    rows[first + 3] = f"{code},{rows[first + 3].split(',')[1]}"
    path = work / "table.csv"
    path.write_text("\n".join(rows) + "\n")
    line = _refused(option, path, work)
    assert "row 4 column 1" in line and expected in line, line
    assert "9223372036854775808" not in line


def test_a_motion_longer_than_memory_holds_is_refused_naming_the_bound(work):
    text = (MOTIONS_DIR / "demo.toml").read_text()
    doc = text.replace("duration = 0.3", "duration = 1e9", 1)
    assert doc != text
    path = work / "long.toml"
    path.write_text(doc)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["run", "play", "--motion", str(path), "--cycles", "1", "--quiet"]) == 2
    line, = err.getvalue().splitlines()
    assert "duration" in line and f"{max_table_samples(2)} samples" in line and "GiB" in line, line
    assert not (work / "runs").exists()


def test_a_param_that_makes_the_motion_too_long_is_refused(work):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["run", "play", "--param", "rise=1e9", "--cycles", "1", "--quiet"]) == 2
    line, = err.getvalue().splitlines()
    assert "motion demo duration" in line and "2e+09 s" in line and f"{max_table_samples(2)} samples" in line, line
    assert not (work / "runs").exists()


def test_an_empty_motion_is_refused_not_taken_for_the_default(work):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = main(["run", "play", "--motion", "", "--cycles", "1", "--quiet"])
        except SystemExit as exc:  # refused by the option parser itself
            code = exc.code
    assert code == 2 and "--motion" in err.getvalue() and "Traceback" not in err.getvalue(), err.getvalue()
    assert len(err.getvalue().strip().splitlines()) == 1
    assert not (work / "runs").exists()
