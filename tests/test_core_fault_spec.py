"""The fault-spec syntax the bench and the rig share (`drivers.fault_spec`)."""

from __future__ import annotations

import pytest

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
