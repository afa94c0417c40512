"""The fault-spec syntax the bench and the rig share (`drivers.fault_spec`)."""

from __future__ import annotations

import pytest

from bench.cli import main
from bench.fault_placement import CycleFault
from drivers.errors import BadValue
from drivers.fault_spec import FaultSpec


@pytest.mark.parametrize("text", ["mux-slip:rate=0.0001234567", "ref-drift:gain=1.0125", "valve-stick:tick=436,ticks=30",
                                  "drop", "spike:every=7,size=-5.5"])
def test_a_spec_written_back_reads_back_the_same(text):
    spec = FaultSpec.parse(text)
    assert str(spec) == text and FaultSpec.parse(str(spec)) == spec


def test_whole_numbers_are_written_without_a_point_and_spaces_are_dropped():
    assert str(FaultSpec.parse(" valve-stick : ticks = 30.0 , tick=7 ")) == "valve-stick:ticks=30,tick=7"


@pytest.mark.parametrize("text, named", [(":rate=1", "NAME"), ("drop:rate", "'rate'"), ("drop:=3", "'=3'"),
                                         ("drop:rate=often", "rate=often"), ("drop:tick=3,tick=4", "'tick'")])
def test_a_malformed_spec_is_refused_naming_the_part(text, named):
    with pytest.raises(BadValue, match=named):
        FaultSpec.parse(text)


def test_a_placed_spec_keeps_the_fault_s_own_parameters_exactly():
    # The runner turns the placement into tick= and the node parses the result: every other
    # parameter must reach it as the user wrote it.
    placed = CycleFault.parse("ref-drift:gain=1.000123456789,cycle=3,row=12")
    armed = FaultSpec.parse(placed.at_tick(912))
    assert armed == FaultSpec("ref-drift", {"gain": 1.000123456789, "tick": 912.0})


def test_a_reference_drift_placed_by_row_keeps_its_rate_which_is_no_trigger():
    # ref-drift's rate= is its drift, gain per second; on any other fault it fires at random,
    # which beside a placement would fire the fault twice over.
    placed = CycleFault.parse("ref-drift:rate=-0.002,cycle=1,row=10")
    assert FaultSpec.parse(placed.at_tick(261)) == FaultSpec("ref-drift", {"rate": -0.002, "tick": 261.0})
    with pytest.raises(BadValue, match="'rate'.*no tick trigger"):
        CycleFault.parse("drop:rate=0.1,cycle=1,row=10")


@pytest.mark.parametrize("rig, text, named", [
    ("robot", "valve-stick:tick=inf", "tick"), ("robot", "spike:tick=nan", "tick"), ("demo", "drop:tick=inf", "tick"),
    ("demo", "drop:tick=3.5", "tick"), ("demo", "drop:tick=-1", "tick"), ("demo", "drop:every=0", "every"),
    ("demo", "stop:every=0.5", "every"), ("mill", "plant-change:kgap=nan", "kgap"), ("mill", "spike:tick=2.5", "tick"),
    ("demo", "ref-drift:rate=0.5", "ref-drift' rate"), ("demo", "ref-drift:rate=-0.02,cycle=1,row=3", "ref-drift' rate"),
])
def test_a_fault_that_could_never_fire_or_has_no_number_is_refused_before_the_run(rig, text, named, tmp_path, capsys):
    # Before, infinities and NaNs raised a traceback (or killed the serving node), and a
    # fractional or negative tick, or a period below one tick, armed a fault that never fired.
    log = tmp_path / "never.mcap"
    code = main(["run", "play", "--rig", rig, "--cycles", "1", "--fault", text, "--out", str(log), "--quiet"])
    err = capsys.readouterr().err
    assert code == 2 and named in err and "Traceback" not in err
    assert not log.exists()
