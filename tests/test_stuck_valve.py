"""Stuck valves at the plant's own rate (issue 24): the sticks that change the data are found, a clean run finds none.

`bench run play --rig robot --fault valve-stick --cycles 8` with seeds 0 and 1 arms the
robot's sticking spool at its default rate (0.002 a tick on axis 3, 20 ticks each: about 1.3
sticks per 651-tick cycle), so the reference cycles the test compares with hold sticks nobody
saw too. Until 2026-12-23 such a reference pair widened the allowance to ~49 codes for the
whole cycle and none of the 10 and 11 sticks was found (`bench.validation.stick_allowance`
now reads the pairs' disagreement row by row, median of the last eight). The run is built
as the CLI builds it, on the embedded rig, so the node says which ticks were stuck.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.motion import load_motion
from bench.procedures.play import Play
from bench.runner import Runner
from bench.session import open_rig
from bench.validation import Spread, ValidationOptions, stick_allowance
from logs.reader import RunReader
from logs.writer import RunLog

CYCLES = 8


def _play(tmp_path: Path, seed: int, faults: list[str]) -> tuple[dict, list[dict], list[int], np.ndarray]:
    """Play the robot's default motion; the result, the logged cycles, the stuck ticks and the table."""
    path = tmp_path / f"play-{seed}.mcap"
    with open_rig("robot", seed=seed, faults=faults) as rig:
        table = load_motion(rig.profile.default_motion).sample(rig.iface.interval_s, rig.profile).codes
        log = RunLog(path, run={"procedure": "play", "rig": "robot"})
        try:
            result = Runner(rig, Play(table, CYCLES), log).run()
        finally:
            log.close(result={"verdict": "ok"})
        stuck = sorted(rig.node.corrupted_ticks().get("valve-stick", []))
    with RunReader(path) as reader:
        cycles = list(reader.cycles())
    return result, cycles, stuck, table


def test_a_reference_pair_with_an_unseen_stick_widens_the_allowance_only_where_it_stuck_and_only_alone():
    options = ValidationOptions()
    command = np.tile(np.linspace(1000.0, 3000.0, 651)[:, None], (1, 3))
    rows = len(command) - options.stick_window + 1
    clean = np.full((rows, 3), 2.0)  # a clean pair of the robot: ~2 codes of disagreement
    stuck = clean.copy()
    stuck[300:340, 2] = 20.0  # the pair holding a stick nobody saw, on axis 3
    margin, factor = options.stick_margin_codes, options.stick_reference_factor
    alone = stick_allowance([Spread(command, stuck)], options, command)
    assert alone[300, 2] == margin + factor * 20 and alone[100, 2] == alone[500, 2] == margin + factor * 2
    assert np.all(alone[:, :2] == margin + factor * 2)
    for history in ([stuck, clean], [clean, stuck, clean, stuck], [stuck, clean] * 4):
        assert np.all(stick_allowance([Spread(command, codes) for codes in history], options, command)
                      == margin + factor * 2)


@pytest.mark.parametrize("seed", [0, 1])
def test_every_stick_that_changes_the_data_of_a_tested_cycle_is_found(tmp_path, seed):
    result, cycles, stuck, table = _play(tmp_path, seed, ["valve-stick"])
    assert result["verdict"] == "ok" and result["faults"]["valve-stick"]["injected"] >= 10
    moving, found = 0, 0
    for c in cycles:
        rows = np.array([t - c["first_tick"] for t in stuck if c["first_tick"] <= t < c["first_tick"] + c["ticks"]])
        if "valve_stray_ratio" not in c or not rows.size:
            continue  # the first three cycles are the references; a cycle with no stick is the clean test's
        # A stick changes the data only while the loop asks the spool to move: does the stuck
        # axis's command change while one of the cycle's 20-tick sticks lasts? (At rest a
        # stick changes the response by no more than the noise.)
        sticks = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
        if any(np.any(np.diff(table[max(s[0] - 1, 0):s[-1] + 1, 2]) != 0) for s in sticks):
            moving += 1
            found += c["verdict"] == "repeat" and any("stuck valve" in f for f in c["faults"])
    assert moving >= 3  # the rate puts sticks into the motion of several tested cycles
    assert found == moving, f"{found} of {moving} tested cycles stuck during the motion found"


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_clean_run_finds_no_stick(tmp_path, seed):
    result, cycles, stuck, _ = _play(tmp_path, seed, [])
    assert not stuck and result["verdict"] == "ok" and result["spoiled"] == {}
    ratios = [c["valve_stray_ratio"] for c in cycles if "valve_stray_ratio" in c]
    assert len(ratios) == CYCLES - 3 and max(ratios) < 1
