"""Faults placed at a row of a cycle (``--fault NAME:cycle=C,row=R``) land on that row in either clock mode."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest

from bench.cli import main
from bench.fault_placement import CycleFault, split_faults
from bench.procedures.base import CyclePlan
from bench.procedures.play import Play
from bench.runner import RunOptions, Runner, logged_good_ticks
from bench.session import EmbeddedNode, open_rig, resolve_profile
from drivers.errors import BadValue
from logs.reader import RunReader
from logs.writer import RunLog

ROWS = 60


class _Hold:
    """A closed-loop procedure of ``cycles`` cycles that holds each axis at its safe code."""

    name = "hold"

    def __init__(self, cycles: int) -> None:
        self.cycles, self.valid = cycles, 0

    def plan_cycle(self, cycle: int) -> CyclePlan:
        return CyclePlan(ticks=ROWS, control=lambda i, scan: self.safe)

    def finish_cycle(self, data: Any) -> dict[str, Any]:
        self.valid += 1
        return {}

    @property
    def done(self) -> bool:
        return self.valid >= self.cycles

    def result(self) -> dict[str, Any]:
        return {"verdict": "ok"}


def _run(tmp_path, mode: str, loop: str, placed: tuple[CycleFault, ...]) -> tuple[dict, dict, Any]:
    """Run 3 cycles on the demo rig; return the node's spoiled ticks, each logged cycle's ticks, the runner."""
    path = tmp_path / f"{mode}-{loop}.mcap"
    with open_rig("demo", mode=mode, seed=3) as rig:
        safe = np.array([dac.safe_code for dac, _ in rig.profile.axes])
        if loop == "table":
            proc = Play(np.tile(safe, (ROWS, 1)), cycles=3)
        else:
            proc = _Hold(3)
            proc.safe = safe
        log = RunLog(path, run={"procedure": proc.name, "rig": "demo"})
        runner = Runner(rig, proc, log, RunOptions(cycle_faults=placed))
        try:
            result = runner.run()
        finally:
            log.close(result={"verdict": "ok"})
        assert result["verdict"] == "ok", result
        spoiled = rig.node.corrupted_ticks()
    with RunReader(path) as reader:
        samples = reader.samples()
        verdicts = {c["cycle"]: c["verdict"] for c in reader.cycles()}
    ticks = {int(c): samples["tick"][samples["cycle"] == c].tolist() for c in np.unique(samples["cycle"])}
    return spoiled, ticks, (runner, samples, verdicts)


@pytest.mark.parametrize("loop", ["table", "closed"])
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_fault_placed_at_a_row_of_a_cycle_spoils_that_rows_scan(tmp_path, mode, loop):
    # A realtime clock ticks on between cycles, so only the cycle's own start says which tick
    # its row 17 is scanned at; a dropped scan is the one row the cycle's log lacks.
    spoiled, ticks, (_, _, verdicts) = _run(tmp_path, mode, loop, (CycleFault(1, 17, "drop"),))
    first = ticks[1][0]
    assert spoiled["drop"] == [first + 17]
    assert ticks[1][:17] == list(range(first, first + 17))
    assert first + 17 not in ticks[1] and ticks[1][17] == first + 18
    # Play keeps a cycle with one spoiled sample (RunOptions.max_spoiled_pct); a procedure
    # that does not take partial cycles has it run again.
    assert verdicts[1] == ("ok" if loop == "table" else "repeat") and verdicts[2] == "ok"


@pytest.mark.parametrize("loop", ["table", "closed"])
def test_the_good_ticks_the_runner_counts_are_the_scans_it_logged_in_realtime_too(tmp_path, loop):
    # In realtime a table's rows are first seen a tick after their ticks (`CanInterface.stream`):
    # the embedded bad-sample count must compare the node's spoiled ticks with the ticks delivered.
    _, _, (runner, samples, verdicts) = _run(tmp_path, "realtime", loop, ())
    assert runner.state.good_ticks == logged_good_ticks(samples["cycle"], samples["tick"], verdicts)


def test_the_placement_is_parsed_apart_from_the_fault_and_bad_placements_are_named():
    now, later = split_faults(["mux-slip:rate=0.01", "valve-stick:cycle=4,row=35,ticks=30", "drop:row=0,cycle=2"])
    assert now == ["mux-slip:rate=0.01"]
    assert later == [CycleFault(4, 35, "valve-stick:ticks=30"), CycleFault(2, 0, "drop")]
    assert later[0].at_tick(1662) == "valve-stick:ticks=30,tick=1662" and later[1].at_tick(9) == "drop:tick=9"
    for text, named in (("valve-stick:cycle=4", "row"), ("drop:row=3", "cycle"), ("drop:cycle=1.5,row=2", "cycle"),
                        ("drop:cycle=1,row=-2", "row"), ("drop:cycle=inf,row=2", "cycle"),
                        ("drop:cycle=1,row=nan", "row"), ("drop:cycle=1,cycle=2,row=0", "cycle"), ("drop:cycle=1,row=2,tick=7", "tick"),
                        ("spike:cycle=1,row=2,rate=0.1", "rate")):
        with pytest.raises(BadValue, match=named):
            CycleFault.parse(text)


def test_a_placed_fault_its_cycle_cannot_take_is_not_armed_and_the_run_says_so(tmp_path, capsys):
    # A row past its cycle's end would fire in a later cycle; a cycle the run never reaches never
    # comes. Both are reported (stderr, the result, the log), the last row is still armed.
    log = tmp_path / "placed.mcap"
    code = main(["run", "play", "--rig", "demo", "--cycles", "2", "--fault", "drop:cycle=0,row=251",
                 "--fault", "drop:cycle=9,row=3", "--fault", "duplicate:cycle=1,row=250", "--out", str(log), "--json",
                 "--quiet"])
    out, err = capsys.readouterr()
    result = json.loads(out)
    assert code == 0 and result["injected"] == {"duplicate": 1}
    assert result["placed_not_armed"] == ["drop at cycle 0, row 251: that cycle had 251 rows",
                                          "drop at cycle 9, row 3: the run ended before it (its cycles were 0..1)"]
    assert err.count("warning: fault not armed") == 2
    with RunReader(log) as reader:
        warned = [m for m in reader.messages("/bench/event") if m["kind"] == "warning"]
        assert len(warned) == 1 and "row 251 is past the 251 rows of cycle 0" in warned[0]["message"]
        assert reader.result["placed_not_armed"] == result["placed_not_armed"]


def test_a_bad_placed_fault_is_refused_before_the_run_starts_and_leaves_no_log(tmp_path, capsys):
    log = tmp_path / "never.mcap"
    code = main(["run", "play", "--rig", "mill", "--motion", "mill-square", "--fault", "valve-stik:cycle=1,row=3",
                 "--out", str(log), "--quiet"])
    assert code == 2 and "valve-stik" in capsys.readouterr().err
    assert not log.exists()
    code = main(["run", "play", "--rig", "mill", "--motion", "mill-square",
                 "--fault", "valve-stick:cycle=1,row=3,tiks=4", "--out", str(log), "--quiet"])
    assert code == 2 and "tiks" in capsys.readouterr().err and not log.exists()


def test_a_node_asked_for_a_cycle_placement_says_it_counts_ticks():
    with pytest.raises(BadValue, match="tick=N here"):
        with open_rig("demo", faults=["drop:cycle=1,row=2"]):
            pass


def test_a_placed_fault_needs_the_embedded_rig():
    # A rig in another process counts its own ticks: there, faults are placed with tick= on `bench rig serve`.
    node = EmbeddedNode("virtual:placement-remote", resolve_profile("demo"), 0, (), 1)
    try:
        with open_rig("demo", "virtual:placement-remote", embedded=False) as rig:
            with pytest.raises(BadValue, match="embedded rig"):
                Runner(rig, Play(np.tile(rig.profile.safe_codes[:2], (5, 1)), cycles=1),
                       options=RunOptions(cycle_faults=(CycleFault(1, 3, "drop"),)))
    finally:
        node.close()
