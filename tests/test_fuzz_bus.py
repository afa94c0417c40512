"""Whole-bus fuzzing (SPEC §3.3, §12): junk frames on the embedded rig's channel while `play` runs.

`tests/test_core_codec.py` fuzzes each decoder frame by frame. Here a third party on the bus
injects random frames — error frames, short and long hot frames, other nodes' traffic, random
commands and DAC frames to the node — before every cycle of a running `play`. The run must
end (a verdict, never a hang: every wait has a deadline), any failure must be a typed fault
the runner logged, every logged sample must have passed the REF check, and the bench's
counters must count the junk it read.
"""

from __future__ import annotations

from typing import Any

import can
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.motion import load_motion
from bench.procedures.play import Play
from bench.runner import RunOptions, Runner
from bench.session import open_rig
from drivers import frames

ADC_IDS = list(range(0x310, 0x318))
IDS = [0x081, 0x101, 0x181, 0x201, 0x082, 0x182, 0x320, 0x7FF, *ADC_IDS]

RANDOM = st.builds(
    lambda fid, data, err, ext: can.Message(arbitration_id=fid, data=data, is_error_frame=err, is_extended_id=ext),
    st.sampled_from(IDS) | st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans(), st.booleans())
# Well-formed DAC frames for ticks around the run's: the node ticks on them, so the bench sees
# scans it never asked for and must count them (duplicate, lost) and repeat or fail the cycle.
# (Forged well-formed ADC frames are left out: a second sender of the node's own IDs with a
# plausible tick and REF is indistinguishable from the node on classic CAN.)
FORGED_DAC = st.builds(lambda tick: can.Message(arbitration_id=0x201, data=frames.pack_codes(tick, (2048,) * 4),
                                                is_extended_id=False), st.integers(0, 40))
JUNK = st.one_of(RANDOM, RANDOM, FORGED_DAC)


class MemoryLog:
    """The runner's log, kept in lists (the fuzz checks what would have been written)."""

    def __init__(self) -> None:
        self.samples: list[dict[str, Any]] = []
        self.events: list[dict[str, Any]] = []

    def sample(self, message: dict[str, Any]) -> None:
        self.samples.append(message)

    def event(self, message: dict[str, Any]) -> None:
        self.events.append(message)

    def bus_stats(self, message: dict[str, Any]) -> None:
        """Not checked here."""

    def cycle(self, message: dict[str, Any]) -> None:
        """Not checked here."""

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        """Not checked here (the rig profile)."""


class JunkedPlay(Play):
    """`Play` that has a third party put one batch of junk on the bus before each cycle."""

    def __init__(self, table, cycles: int, injector: can.BusABC, batches: list[list[can.Message]]) -> None:
        super().__init__(table, cycles)
        self._injector, self._batches = injector, batches

    def plan_cycle(self, cycle: int):
        """Send this cycle's junk (sent before the cycle's own frames, so read before them), then play."""
        for msg in self._batches[cycle] if cycle < len(self._batches) else ():
            self._injector.send(msg)
        return super().plan_cycle(cycle)


@settings(max_examples=15, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(batches=st.lists(st.lists(JUNK, max_size=12), min_size=3, max_size=3))
def test_junk_on_the_bus_never_hangs_never_becomes_data(batches):
    with open_rig("demo", timeout_s=0.05) as rig:
        channel = rig.url.split(":", 1)[1]
        injector = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            table = load_motion("soak").sample(rig.iface.interval_s, rig.profile).codes
            log = MemoryLog()
            runner = Runner(rig, JunkedPlay(table, 3, injector, batches), log,
                            RunOptions(max_cycles=8, max_repeats=3))
            result = runner.run()
        finally:
            injector.shutdown()
    assert result["verdict"] in ("ok", "fault", "cycle-limit")
    if result["verdict"] == "fault":
        assert any(e["kind"] == "fault" for e in log.events), "a failed run says why"
    ref, tol = rig.profile.ref_code, rig.profile.ref_tolerance
    assert all(abs(s["ref"] - ref) <= tol for s in log.samples), "a scan that failed the REF check was logged"
    if result["verdict"] == "ok":  # every junk frame was read before the last cycle's own frames
        link = result["link"]
        assert link["error_frames"] == sum(m.is_error_frame for b in batches for m in b)
        short_hot = sum(not m.is_error_frame and m.arbitration_id in ADC_IDS and len(m.data) != 8
                        for b in batches for m in b)
        assert link["bad_frames"] >= short_hot
