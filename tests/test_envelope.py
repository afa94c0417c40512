"""The command envelope: refused before a run, limited in a closed loop, clamped by the rig's node."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.cli import main
from bench.envelope import PERSISTENT_TICKS, CommandLimiter, EnvelopeStop, check_table
from bench.motion import load_motion
from bench.procedures import spec
from bench.procedures.base import CyclePlan
from bench.procedures.tablefile import format_table
from bench.runner import RunOptions, Runner
from bench.session import open_rig
from bench.validation import ValidationOptions
from logs.reader import RunReader
from logs.schema import TOPIC_EVENT
from drivers.profiles import load_profile


def _play(capsys, *args):
    code = main(["run", "play", "--cycles", "1", "--json", "--quiet", *args])
    out, err = capsys.readouterr()
    return code, out, err.strip()


# --- before the run -----------------------------------------------------------------------------

def test_a_motion_eleven_times_too_fast_is_refused_naming_axis_row_and_velocity(tmp_path, capsys):
    log = tmp_path / "never.mcap"
    code, out, err = _play(capsys, "--rig", "robot", "--param", "rise=0.02", "--out", str(log))
    assert code == 2 and out == "" and not log.exists()  # refused before any log
    assert len(err.splitlines()) == 1
    assert err.startswith("bench: error: motion vernon-6.14 axis swing row 101 (segment 'rise') velocity: got 73.6312,")
    assert "expected ≤ max_velocity 2 rad/s (rig robot" in err


def _demo_table(tmp_path, table, name="t.csv"):
    path = tmp_path / name
    path.write_text(format_table(np.asarray(table), ("u0", "u1")))
    return path


def test_a_full_scale_one_sample_step_is_refused(tmp_path, capsys):
    table = [[2048, 2048]] * 40 + [[4095, 2048]] + [[4095, 2048]] * 40
    code, _, err = _play(capsys, "--table", str(_demo_table(tmp_path, table)), "--out", str(tmp_path / "x.mcap"))
    assert code == 2 and len(err.splitlines()) == 1
    assert "axis u0 row 40 (segment 'table') velocity: got 999.267," in err and "max_velocity 40 V/s" in err


@pytest.mark.parametrize("rows", [1, 2])
def test_a_table_too_short_to_be_a_motion_is_refused(tmp_path, capsys, rows):
    code, _, err = _play(capsys, "--table", str(_demo_table(tmp_path, [[2048, 2048]] * rows)))
    assert code == 2 and err == (f"bench: error: --table {tmp_path / 't.csv'} rows: got {rows}, expected at least 3 "
                                 "(one row is no motion; a truncated table file plays as far as it goes)")


def test_a_truncated_table_file_is_refused(tmp_path, capsys):
    codes = load_motion("demo").sample(0.01, load_profile("demo")).codes
    text = format_table(codes, ("u0", "u1"))
    cut_in_a_row = text[: text.index("\n", len(text) // 2) + 6]  # the last row lost its second column
    cut_in_a_number = text[: text.index(",", len(text) // 2) + 2]  # the last code lost its last digits
    path = tmp_path / "cut.csv"
    path.write_text(cut_in_a_row)
    code, _, err = _play(capsys, "--table", str(path))
    assert code == 2 and err.startswith(f"bench: error: --table {path}: got ") and len(err.splitlines()) == 1
    path.write_text(cut_in_a_number)
    code, _, err = _play(capsys, "--table", str(path))
    assert code == 2 and " velocity: got " in err and len(err.splitlines()) == 1


def test_the_shipped_motions_and_their_tables_are_within_their_rigs_envelopes():
    for rig, motion in [("demo", "demo"), ("robot", "vernon-6.14"), ("robot", "vernon-8.11"), ("mill", "mill-square")]:
        profile = load_profile(rig)
        codes = load_motion(motion).sample(profile.sample_interval_s, profile).codes
        assert check_table(codes, profile, profile.sample_interval_s) == [], (rig, motion)


def test_allow_beyond_limits_runs_it_and_records_what_it_broke(tmp_path, capsys):
    log = tmp_path / "past.mcap"
    code, out, err = _play(capsys, "--rig", "demo", "--param", "rise=0.05", "--allow-beyond-limits", "--out", str(log))
    assert code == 0 and json.loads(out)["verdict"] == "ok"
    assert err.startswith("warning: beyond the rig's limits (--allow-beyond-limits): motion demo axis u0 row ")
    with RunReader(log) as reader:
        events = [e for e in reader.messages(TOPIC_EVENT) if e["kind"] == "beyond-limits"]
        parameters = reader.metadata["run"]["parameters"]
    assert len(events) == len(err.splitlines()) >= 1 and "velocity" in events[0]["message"]
    assert parameters["allow_beyond_limits"] is True
    assert parameters["beyond_limits"] == [e["message"] for e in events]


# --- in a closed loop ---------------------------------------------------------------------------

def test_the_limiter_holds_range_and_slew_and_counts_each_limited_tick():
    limiter = CommandLimiter(low=[100, 0], high=[4000, 4095], slew=[50.0, math.inf], names=["a", "b"])
    limiter.hold([1000, 2000])
    assert limiter.limit([1030, 4200]) == [1030, 4095]  # within slew; b beyond its range
    assert limiter.limit([2000, 10]) == [1080, 10]       # a slews 50 a tick
    assert limiter.limit([1080.0, 10]) == [1080.0, 10]   # what needs no limiting passes as it came
    assert limiter.limited_ticks == [1, 1] and limiter.total == 2
    assert limiter.limit([float("nan"), "x"])[1] == "x"  # not numbers: for the runner's own check


def test_persistent_limiting_raises_a_safe_stop():
    limiter = CommandLimiter(low=[0], high=[4095], slew=[10.0], names=["a"], persistent_ticks=5)
    limiter.hold([0])
    for _ in range(4):
        limiter.limit([4095])
    with pytest.raises(EnvelopeStop, match="axis a limited for 5 ticks in a row"):
        limiter.limit([4095])


NO_SPIKE_TEST = RunOptions(validation=ValidationOptions(check_spikes=False))


class _Log:
    def __init__(self):
        self.events = []

    def event(self, message):
        self.events.append(message)

    def __getattr__(self, kind):
        return lambda *a, **k: None


class _Stepper:
    """Axis u0 of the demo rig asked to jump by ``step`` codes at tick 10, held there for ``hold`` ticks."""

    name = "stepper"

    def __init__(self, step, hold, ticks=150):
        self.step, self.hold, self.ticks, self.cycles = step, hold, ticks, 0

    def plan_cycle(self, cycle):
        return CyclePlan(ticks=self.ticks, control=lambda i, scan: [2048 + self.step if 10 <= i < 10 + self.hold
                                                                    else 2048, 2048])

    def finish_cycle(self, data):
        self.cycles += 1
        return {}

    @property
    def done(self):
        return self.cycles >= 1

    def result(self):
        return {"verdict": "ok"}


def test_a_closed_loop_jump_past_the_slew_rate_is_limited_counted_and_logged():
    log = _Log()
    with open_rig("demo") as rig:
        # demo slew: 1638 codes a tick; the jump itself is what the spike test would call a spike
        result = Runner(rig, _Stepper(step=2040, hold=5), log, NO_SPIKE_TEST).run()
    assert result["verdict"] == "ok"
    assert result["envelope_limited_ticks"] == {"u0": 2, "u1": 0}  # up at tick 10, down at tick 15
    assert [e["data"] for e in log.events if e["kind"] == "envelope"] == [{"cycle": 0, "limited_ticks": 2}]


def test_a_closed_loop_that_keeps_asking_past_the_range_is_stopped_safely():
    log = _Log()
    with open_rig("demo") as rig:
        result = Runner(rig, _Stepper(step=4000, hold=200, ticks=200), log, NO_SPIKE_TEST).run()
        assert rig.node.dac_out.tolist() == rig.profile.safe_codes.tolist()
    assert result["verdict"] == "fault" and result["stopped_by"] == "EnvelopeStop"
    assert result["reason"].startswith(f"EnvelopeStop: axis u0 limited for {PERSISTENT_TICKS} ticks in a row")
    assert result["envelope_limited_ticks"]["u0"] == PERSISTENT_TICKS


@pytest.mark.parametrize("argv", [
    ["selftune", "--rig", "mill", "--duration", "4"],
    ["mracs", "--rig", "demo", "--plant-hz", "6.366,5", "--plant-zeta", "1,0.5", "--interval", "0.005"],
])
def test_the_shipped_closed_loops_never_touch_the_limiter(argv, tmp_path, capsys):
    code = main(["run", *argv, "--json", "--quiet", "--out", str(tmp_path / "loop.mcap")])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["verdict"] in spec(argv[0]).success_words
    assert set(report["envelope_limited_ticks"].values()) == {0}


# --- at the rig's node --------------------------------------------------------------------------

def test_the_node_clamps_codes_past_its_hard_limits_and_reports_each_clamp():
    """The mill's position reference is limited to 1639..2457 codes; a bench that sends past it is clamped."""
    with open_rig("mill") as rig:
        index = rig.profile.axes[0][0].index
        row = rig.profile.safe_codes.tolist()
        row[index] = 4000
        rig.iface.exchange(row)
        assert rig.node.dac_out[index] == 2457 and rig.node.clamps == 1
        row[index] = 2000
        rig.iface.exchange(row)
        assert rig.node.dac_out[index] == 2000 and rig.node.clamps == 1
        rig.iface.poll(0.15)  # a heartbeat carries the count to the bench
        assert rig.iface.heartbeat.errors == 1
