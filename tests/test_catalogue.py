"""Adding a procedure is one module and one registry line: it then runs headless and in the console.

The throwaway procedure below is written to a module file of its own and registered by one
`REGISTRY` entry (monkeypatched), exactly what a new procedure takes; nothing else of the
bench is told about it.
"""

from __future__ import annotations

import json
import textwrap

import pytest
from textual.widgets import Checkbox, Input, TabbedContent

from bench.cli import main
from bench.procedures import REGISTRY, spec, specs
from drivers.profiles import HERE as PROFILES_DIR
from logs.reader import RunReader
from test_tui_console import drive, until  # the console pilot helpers

THROWAWAY = textwrap.dedent('''
    """`hold`: hold every axis at one code for some cycles (a throwaway procedure)."""

    from __future__ import annotations

    from dataclasses import dataclass

    import numpy as np

    from bench.procedures.base import CycleData, CyclePlan
    from bench.procedures.spec import ProcedureSpec, setting


    @dataclass
    class HoldOptions:
        cycles: int = setting(2, "cycles to hold", min=1, max=50)
        ticks: int = setting(5, "ticks per cycle", unit="ticks", min=1)
        offset: float = setting(0.0, "offset from the safe codes", unit="codes", group="hold")
        settle: bool = setting(False, "settle first", group="hold")


    class Hold:
        name = "hold"

        def __init__(self, table, cycles):
            self.table, self.cycles, self.completed = table, cycles, 0

        def plan_cycle(self, cycle):
            return CyclePlan(table=self.table)

        def finish_cycle(self, data: CycleData):
            self.completed += 1
            return {"peak_error": np.abs(data.command - data.response).max(axis=0).tolist()}

        @property
        def done(self):
            return self.completed >= self.cycles

        def result(self):
            return {"verdict": "ok" if self.done else "incomplete", "held": self.completed}


    def build(options, run, rig):
        safe = [dac.safe_code + options.offset for dac, _ in rig.profile.axes]
        return Hold(np.tile(safe, (options.ticks, 1)), options.cycles)


    SPEC = ProcedureSpec("hold", "hold every axis at one code", "a test", HoldOptions, build, plays_motion=False)
''')


@pytest.fixture
def registered(tmp_path, monkeypatch):
    """The throwaway module on the path and its one registry line."""
    (tmp_path / "hold_procedure.py").write_text(THROWAWAY)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setitem(REGISTRY, "hold", "hold_procedure")
    return tmp_path


@pytest.fixture
def rig_with_hold_defaults(tmp_path) -> str:
    """The demo profile with a ``[defaults.hold]`` table, as a rig would ship one for the new procedure."""
    profile = tmp_path / "demo-hold.toml"
    profile.write_text((PROFILES_DIR / "demo.toml").read_text() + "\n[defaults.hold]\nticks = 7\n")
    return str(profile)


def test_it_is_in_the_catalogue_and_in_bench_run_help(registered, rig_with_hold_defaults, capsys):
    assert spec("hold").summary == "hold every axis at one code" and "hold" in [s.name for s in specs()]
    with pytest.raises(SystemExit) as exit_:
        main(["run", "--help"])
    assert exit_.value.code == 0
    assert "hold every axis at one code (a test)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["run", "hold", "--help"])
    usage = capsys.readouterr().out
    assert "--ticks TICKS" in usage and "ticks per cycle, ticks (≥ 1; default 5)" in usage
    assert "--settle" in usage and "--motion" not in usage  # it makes its own commands
    with pytest.raises(SystemExit):  # on a rig whose profile has a table for it: that rig's default
        main(["run", "hold", "--rig", rig_with_hold_defaults, "--help"])
    assert "ticks per cycle, ticks (≥ 1; default 7)" in capsys.readouterr().out


def test_it_runs_from_the_command_line_with_its_settings_checked(registered, rig_with_hold_defaults, capsys):
    out = registered / "hold.mcap"
    code = main(["run", "hold", "--rig", rig_with_hold_defaults, "--cycles", "3", "--offset", "4", "--out", str(out),
                 "--json"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and (result["verdict"], result["held"], result["cycles"]) == ("ok", 3, 3)
    assert result["ticks"] == 3 * 7  # the profile's default ticks per cycle
    with RunReader(out) as reader:
        assert reader.run["procedure"] == "hold"
        assert {k: reader.run["parameters"][k] for k in ("cycles", "ticks", "offset")} == {
            "cycles": 3, "ticks": 7, "offset": 4.0}
    with pytest.raises(SystemExit) as exit_:  # the declared range, refused before any rig opens
        main(["run", "hold", "--cycles", "51", "--out", str(registered / "never.mcap")])
    assert exit_.value.code == 2 and "--cycles: expected at most 50, got 51" in capsys.readouterr().err
    assert not (registered / "never.mcap").exists()


def test_its_form_shows_in_the_console_and_runs(registered, rig_with_hold_defaults):
    log = registered / "console-hold.mcap"

    async def script(app, pilot):
        app.query_one("#procedures", TabbedContent).active = "tab-hold"
        await until(pilot, lambda: bool(app.query("#opt-hold-ticks")), "the hold form")
        assert app.query_one("#opt-hold-ticks", Input).value == "7"  # the connected rig's default
        assert isinstance(app.query_one("#opt-hold-settle"), Checkbox)
        app.query_one("#opt-hold-cycles", Input).value = "0"
        await pilot.pause()
        assert "at least 1" in str(app.query_one("#opt-hold-cycles-help").render())
        app.query_one("#opt-hold-cycles", Input).value = "2"
        app.query_one("#opt-hold-out", Input).value = str(log)
        await pilot.pause()
        await pilot.press("f5")
        await until(pilot, lambda: app.last_result is not None, "the hold run to end")

    app = drive(script, rig=rig_with_hold_defaults)
    assert (app.last_result["procedure"], app.last_result["verdict"], app.last_result["held"]) == ("hold", "ok", 2)
    with RunReader(log) as reader:
        assert reader.run["console"] is True and reader.run["parameters"]["ticks"] == 7
