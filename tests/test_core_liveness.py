"""Node-loss detection that does not fire on a loaded machine (issue 24, SPEC §3.4).

In lockstep with the embedded node, a node thread the OS did not run for a while is not lost:
the bench asks it. Across processes the heartbeat timeout widens with the beats' measured
lateness, up to a bound, so a real loss is still caught.
"""

from __future__ import annotations

import time

import can
import pytest

import drivers
from bench.session import open_rig
from drivers import frames
from drivers.errors import RigFault
from drivers.interface import HEARTBEAT_DEAD_MAX_S, HEARTBEAT_DEAD_S
from drivers.profiles import load_profile

DEMO = load_profile("demo")
STALL_S = 0.7  # longer than HEARTBEAT_DEAD_S: the node sends no heartbeat meanwhile


def test_an_embedded_lockstep_node_the_os_stalled_is_asked_not_declared_lost():
    with open_rig("demo", seed=1) as rig:
        step, calls = rig.node.plant.step, []

        def stalled_step(*args, **kwargs):
            # What a loaded machine does to the node's thread: it does not run for a while.
            calls.append(1)
            if len(calls) == 8:
                time.sleep(STALL_S)
            return step(*args, **kwargs)

        rig.node.plant.step = stalled_step
        ticks = [rig.iface.exchange([2100, 2048]).tick for _ in range(12)]
    assert ticks == list(range(1, 13)) and rig.iface.counters.lost == 0


def test_a_silent_embedded_lockstep_node_is_still_lost():
    with open_rig("demo", faults=["stop:tick=5"], timeout_s=0.2) as rig:
        with pytest.raises(RigFault, match="node 1 lost: no answer to STATUS within 0.2 s"):
            for _ in range(20):
                rig.iface.exchange([2100, 2048])


def _beat(bus: can.BusABC, stamp: float) -> None:
    frame_id, data = frames.encode("Heartbeat", {"State": 1, "FaultFlags": 0, "Tick": 0, "Overruns": 0, "Errors": 0},
                                   1)
    bus.send(can.Message(timestamp=stamp, arbitration_id=frame_id, data=data, is_extended_id=False))


def test_the_heartbeat_timeout_widens_with_the_measured_lateness_of_the_beats_up_to_a_bound():
    # A stock python-can virtual bus keeping the sender's timestamps plays a node's heartbeats.
    node = can.Bus(interface="virtual", channel="liveness-beats", preserve_timestamps=True)
    try:
        with drivers.connect("virtual:liveness-beats", DEMO) as iface:
            t = 1000.0
            for _ in range(5):
                t += 0.1
                _beat(node, t)
            iface.poll(0.05)  # the beats are queued already: this reads them
            assert iface.dead_after_s == pytest.approx(HEARTBEAT_DEAD_S)  # punctual beats: 0.45 s
            _beat(node, t + 0.1 + 0.1)  # one beat 0.1 s late
            iface.poll(0.05)  # the beats are queued already: this reads them
            assert iface.dead_after_s == pytest.approx(HEARTBEAT_DEAD_S + 3 * 0.1)
            _beat(node, t + 0.2 + 0.1 + 0.5)  # 0.5 s late: widened no further than the bound
            iface.poll(0.05)  # the beats are queued already: this reads them
            assert iface.dead_after_s == HEARTBEAT_DEAD_MAX_S
    finally:
        node.shutdown()
