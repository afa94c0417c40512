"""Fuzzing `bench run` (issue 24): every option of every procedure, and the files it reads or writes.

The options come from the catalogue (`ProcedureSpec.fields` and `RunSettings`), so a new
procedure or setting is fuzzed without touching this file. Each example gives one option a
hostile value — random text, nan, ±inf, huge or negative numbers, lists of them; for a file
option random bytes, a truncated shipped file, Latin-1 text, a folder, a missing file or a
file in a missing folder — and runs ``bench.cli.main`` in-process. Whatever the value:

- nothing escapes as an exception (a traceback);
- the exit is 2 with one ``error`` line and no log in the run's folder, or the run was valid:
  it ran (exit 0 or 1) and did not end on a check that came too late (``fault: BadValue``,
  a Python error caught by the runner);

A valid run is cut to ``--max-cycles 2`` so that the fuzz stays cheap.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.cli import main
from bench.motion.loader import MOTIONS_DIR
from bench.procedures import specs
from bench.procedures.spec import SettingField, fields_of, number, numbers, path, whole_list
from bench.start import RunSettings
from drivers.profiles import HERE as PROFILES_DIR

EXAMPLES = 120
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

# Where each procedure runs: the rig its defaults suit (a PRBS or self-tuning test needs the
# mill's single loop; the others play motions on the two-channel demo rig).
RIGS = {"identify": "mill", "selftune": "mill", "mracs": "robot"}
# Not fuzzed: how the rig is reached (random text there would name buses and hosts), the
# clock mode (realtime runs in wall-clock time) and the cycle cap the test sets itself.
SKIPPED = {"transport", "node", "mode", "max_cycles"}
FILES = {"rig", "motion", "out"}  # RunSettings fields naming files; procedures' are Path-valued
LATE = re.compile(r"^(fault|error): (BadValue|ProfileError|\w*Error|\w*Exception)\b", re.MULTILINE)

NUMBERS = st.one_of(
    st.sampled_from(["nan", "inf", "-inf", "1e300", "-1e300", "1e99", "99999999999999999999", "-1", "0",
                     "-0", "1e-300", "2147483648", "0x10", "1_000", " 3 ", "1,", ",", "--1"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-2**70, 2**70).map(str),
    st.integers(-3, 300).map(str),
)
TEXT = st.one_of(st.text(max_size=12), st.sampled_from(["", " ", "=", "a=b", "x=nan", "1-", "-", "5-1", "0-0", "\x00"]))
LISTS = st.lists(NUMBERS | st.integers(-5, 50).map(str), min_size=1, max_size=4).map(",".join)


def _cases() -> list[tuple[str, SettingField]]:
    cases = []
    for spec in specs():
        run_fields = [f for f in fields_of(RunSettings) if spec.plays_motion or f.setting.scope != "motion"]
        for field in [*spec.fields(), *run_fields]:
            if field.name not in SKIPPED:
                cases.append((spec.name, field))
    return cases


CASES = _cases()


def _is_file_option(field: SettingField) -> bool:
    return field.name in FILES or field.setting.parse is path


@st.composite
def hostile_file(draw: st.DrawFn, folder: Path) -> str:
    """A path to something that is not a good file of its kind."""
    kind = draw(st.sampled_from(["bytes", "truncated", "latin1", "folder", "missing", "missing-folder", "empty"]))
    target = folder / f"input-{kind}.toml"
    if kind == "bytes":
        target.write_bytes(draw(st.binary(max_size=200)))
    elif kind == "truncated":
        source = draw(st.sampled_from(sorted(MOTIONS_DIR.glob("*.toml")) + sorted(PROFILES_DIR.glob("*.toml"))))
        data = source.read_bytes()
        target.write_bytes(data[:draw(st.integers(0, len(data) - 1))])
    elif kind == "latin1":
        target.write_bytes("name = \"Vernon café\"\n# ü ß é\n".encode("latin-1"))
    elif kind == "folder":
        target = folder / "a-folder"
        target.mkdir(exist_ok=True)
    elif kind == "missing-folder":
        target = folder / "no-such-folder" / "x.toml"
    elif kind == "empty":
        target.write_bytes(b"")
    return str(target)


def _value(draw: st.DrawFn, field: SettingField, folder: Path) -> str:
    if _is_file_option(field) and draw(st.booleans()):
        return draw(hostile_file(folder))
    if isinstance(field.default, (int, float)) or field.setting.parse is number:
        return draw(NUMBERS | TEXT)
    if isinstance(field.default, list) or field.setting.parse in (numbers, whole_list):
        return draw(LISTS | NUMBERS | TEXT)
    return draw(TEXT | NUMBERS)


def _run(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse: a usage error
            code = exc.code if isinstance(exc.code, int) else 2
    return code, err.getvalue()


def _logs_in(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.suffix == ".mcap" or p.name.endswith(".partial")]


@FUZZ
@given(data=st.data())
def test_no_option_value_ends_in_a_traceback_or_a_late_check(data, tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    name, field = data.draw(st.sampled_from(CASES), label="option")
    if field.is_flag:
        args = [field.flag]
    else:
        args = [f"{field.flag}={_value(data.draw, field, folder)}"]
    argv = ["run", name, *args, "--max-cycles", "2", "--quiet"]
    if field.name != "rig" and name in RIGS:
        argv += ["--rig", RIGS[name]]
    if field.name != "out":
        argv += ["--out", str(folder / "run.mcap")]
    cwd = os.getcwd()
    os.chdir(folder)  # a default log path (runs/…) lands in the example's folder
    try:
        code, err = _run(argv)
    finally:
        os.chdir(cwd)
    assert "Traceback" not in err, (argv, err)
    assert code in (0, 1, 2), (argv, code, err)
    if code == 2:
        assert "error" in err.strip().splitlines()[-1], (argv, err)
        assert _logs_in(folder) == [], (argv, err, _logs_in(folder))
    else:
        assert not LATE.search(err), ("a check came only once the run had started", argv, err)

