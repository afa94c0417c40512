"""The driver against the embedded virtual node on a real python-can bus (lockstep unless said)."""

from __future__ import annotations

import copy
import time

import can
import numpy as np
import pytest

import drivers
from bench.session import open_rig
from drivers.errors import BadValue, BenchError, FrameLost, MuxSlip, ProfileError, RigFault
from drivers.frames import ClockMode, NodeState, Opcode
from drivers.transports.virtual import CopyingVirtualBus
from drivers import profiles
from virtual_rig.node import RigNode
from virtual_rig.plants import make_plant
from drivers.profiles import load_profile


def play(rig, n=60, start=2048):
    codes = [[start + 8 * (i % 40), 4095 - start // 2 - i] for i in range(n)]
    return [rig.iface.exchange(c) for c in codes]


def test_identify_and_first_scan_reads_ref():
    with open_rig("demo", seed=1) as rig:
        ident = rig.iface.identify()
        assert (ident.node, ident.dac_count) == (1, 2)
        assert rig.first_scan.tick == 0 and rig.first_scan.ref == rig.profile.ref_code
        scan = rig.iface.exchange([3000, 1000])
        assert scan.tick == 1 and scan.codes.shape == (2,)


def test_demo_plant_follows_its_command_through_the_bus():
    with open_rig("demo", seed=1) as rig:
        for _ in range(150):
            scan = rig.iface.exchange([3000, 1000])
        assert abs(scan.codes[0] - 3000) <= 4 and abs(scan.codes[1] - 1000) <= 4
        assert scan.values[0] == pytest.approx(rig.profile.adc("y0").cal.to_value(scan.codes[0]))


def test_lockstep_is_reproducible_with_a_seed_and_differs_by_noise_across_seeds():
    runs = {}
    for seed in (7, 7, 8):
        with open_rig("demo", seed=seed) as rig:
            runs.setdefault(seed, []).append(np.array([s.codes for s in play(rig)]))
    a, b = runs[7]
    assert np.array_equal(a, b)
    diff = np.abs(runs[8][0] - a)
    assert diff.max() > 0 and diff.max() <= 8  # only the sensor noise differs


def test_stream_equals_exchange_tick_for_tick():
    table = [[2048 + 10 * i, 2048 - 5 * i] for i in range(100)]
    with open_rig("demo", seed=3) as rig:
        one_by_one = np.array([rig.iface.exchange(row).codes for row in table])
    with open_rig("demo", seed=3) as rig:
        result = rig.iface.stream(table, window=8)
    assert not result.faults
    assert np.array_equal(np.array([s.codes for s in result.scans]), one_by_one)


@pytest.mark.parametrize("bad", [[4096, 0], [-1, 0], [1.5, 0], [0, 0, 0, 0, 0]])
def test_codes_outside_the_dac_are_refused(bad):
    with open_rig("demo") as rig:
        with pytest.raises(BadValue, match="dac codes"):
            rig.iface.exchange(bad)
        assert rig.iface.exchange([2048, 2048]).tick == 1  # the link is unharmed


@pytest.mark.parametrize("interval", [50e-6, 1.5, 0.0])
def test_sample_interval_outside_the_clock_range_is_refused(interval):
    with pytest.raises(BadValue, match="sample interval"):
        with open_rig("demo", interval_s=interval):
            pass


def test_unknown_transport_rig_and_channel_are_named():
    with pytest.raises(BadValue, match="transport"):
        with open_rig("demo", "carrier-pigeon:1"):
            pass
    with pytest.raises(ProfileError, match="no-such-rig"):
        with open_rig("no-such-rig"):
            pass
    with pytest.raises(ProfileError, match="no-such-channel"):
        with open_rig("demo", channels=["y0", "no-such-channel"]):
            pass
    with pytest.raises(BadValue, match="ff11"):
        drivers.open_bus("udp_multicast:ff02::1")  # link-local: leaves the host, refused


def test_mux_slip_is_detected_resynchronised_and_never_delivered():
    with open_rig("demo", seed=2, faults=["mux-slip:tick=20"]) as rig:
        good, slips = [], 0
        for i in range(60):
            try:
                good.append(rig.iface.exchange([2100, 2000]))
            except MuxSlip as exc:
                slips += 1
                assert exc.ref_read != rig.profile.ref_code
        assert rig.node.fault_counts()["mux-slip"] == 1
        assert slips == 1 and rig.iface.counters.mux_slips == 1 and rig.iface.counters.resyncs == 1
        assert all(s.ref == rig.profile.ref_code for s in good) and len(good) == 59
        assert [s.tick for s in good] == [t for t in range(1, 61) if t != 20]


def test_mux_slips_in_a_stream_are_counted_and_the_stream_recovers():
    with open_rig("demo", seed=2, faults=["mux-slip:every=50"]) as rig:
        result = rig.iface.stream([[2048, 2048]] * 400, window=8)
        injected = rig.node.fault_counts()["mux-slip"]
        assert injected == 8
        assert rig.iface.counters.resyncs == injected
        assert len(result.faults) == rig.iface.counters.mux_slips >= injected
        assert all(s.ref == rig.profile.ref_code for s in result.scans if s is not None)


@pytest.mark.parametrize("fault,counter", [("drop", "lost"), ("duplicate", "duplicate"), ("delay", "out_of_order")])
def test_frame_faults_are_detected_and_counted(fault, counter):
    with open_rig("demo", seed=4, faults=[f"{fault}:tick=10"], timeout_s=0.1) as rig:
        delivered, lost = [], 0
        for _ in range(30):
            try:
                delivered.append(rig.iface.exchange([2048, 2048]).tick)
            except FrameLost:
                lost += 1
        assert getattr(rig.iface.counters, counter) == 1
        assert rig.node.fault_counts()[fault] == 1
        assert len(set(delivered)) == len(delivered), "no tick delivered twice"
        assert len(delivered) + lost == 30
        assert delivered == sorted(delivered)


def test_error_frames_on_the_bus_are_counted_and_ignored():
    with open_rig("demo", faults=["error-frame:every=10"]) as rig:
        scans = play(rig, 50)
        assert rig.iface.counters.error_frames == rig.node.fault_counts()["error-frame"] == 5
        assert [s.tick for s in scans] == list(range(1, 51))


def test_ref_drift_is_corrected_ratiometrically():
    with open_rig("demo", seed=5) as rig:
        clean = [rig.iface.exchange([3000, 1500]).codes for _ in range(100)][-1]
    with open_rig("demo", seed=5, faults=["ref-drift:gain=1.005"]) as rig:
        drifted = [rig.iface.exchange([3000, 1500]) for _ in range(100)][-1]
        assert drifted.ref == round(rig.profile.ref_code * 1.005)
        assert drifted.raw[1] - clean[0] >= 12  # uncorrected, the channel reads high
        assert np.abs(drifted.codes - clean).max() <= 1


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_answer_tick_is_the_tick_of_the_scan_answering_row_0(mode):
    # The runner places faults by row with it; a realtime table is first seen a tick later.
    with open_rig("demo", mode=mode, interval_s=0.02) as rig:
        iface = rig.iface
        iface.catch_up()
        expected = iface.answer_tick(streamed=True)
        scans = iface.stream([[2048, 2048]] * 5).scans
        assert [s.tick for s in scans] == list(range(expected, expected + 5))
        iface.catch_up()
        expected = iface.answer_tick(streamed=False)
        assert [iface.exchange([2048, 2048]).tick for _ in range(3)] == list(range(expected, expected + 3))


def test_ref_drift_placed_at_a_tick_starts_at_that_scan():
    with open_rig("demo", seed=5, faults=["ref-drift:gain=1.005,tick=40"]) as rig:
        refs = [rig.iface.exchange([3000, 1500]).ref for _ in range(60)]
        assert set(refs[:39]) == {rig.profile.ref_code}  # scans of ticks 1..39
        assert set(refs[39:]) == {round(rig.profile.ref_code * 1.005)}
        assert rig.node.fault_counts()["ref-drift"] == 1
    with pytest.raises(BadValue, match="every"):
        with open_rig("demo", faults=["ref-drift:gain=1.005,every=40"]):
            pass
    with open_rig("demo", seed=5, faults=["ref-drift:rate=0.01,tick=40"]) as rig:
        # 1 % a second at 10 ms: the reference gains 1e-4 a scan after tick 40's.
        refs = [rig.iface.exchange([3000, 1500]).ref for _ in range(80)]
        ticks = np.arange(1, 81)
        assert refs == [round(rig.profile.ref_code * (1 + 1e-4 * max(0, t - 40))) for t in ticks]


def test_node_stop_is_a_clear_fault_not_a_hang():
    with open_rig("demo", faults=["stop:tick=5"], timeout_s=0.2) as rig:
        with pytest.raises((RigFault, drivers.LinkTimeout)):
            play(rig, 20)


def test_realtime_watchdog_puts_the_dacs_at_safe_codes_when_the_bench_goes_silent():
    # 40 ticks of 5 ms: long enough that a busy CI machine does not trip it while the bench talks.
    with open_rig("demo", mode="realtime", interval_s=0.005) as rig:
        iface = rig.iface
        iface.system.watchdog(40)
        for _ in range(20):
            iface.exchange([3500, 600])
        assert iface.dac.read()[:2] == (3500, 600)
        # The bench now sends nothing; the next heartbeats must report the trip.
        for _ in range(60):
            iface.poll(0.05)
            if iface.heartbeat and iface.heartbeat.state == NodeState.FAULT:
                break
        assert iface.heartbeat.state == NodeState.FAULT
        assert iface.dac.read() == tuple(rig.profile.safe_codes)
        with pytest.raises(BenchError):
            iface.clock.configure(0.01)  # refused in FAULT until RESET
        iface.system.reset()
        assert iface.system.status()[0] == NodeState.IDLE


def test_after_a_pause_a_realtime_command_is_known_late_and_catch_up_starts_afresh():
    """A command for a tick the node took during a pause is counted late (its scan was on the
    bus before it); `catch_up` drops the pause's scans and starts from a fresh one."""
    with open_rig("demo", mode="realtime", interval_s=0.05) as rig:
        iface = rig.iface
        iface.exchange([3000, 1000])
        assert iface.counters.late_commands == 0
        iface.poll(0.3)  # the bench pauses; the node takes about six ticks
        paused_at = iface.tick
        iface.exchange([3000, 1000])  # addressed to the tick after the pause began: long taken
        assert iface.counters.late_commands == 1
        iface.poll(0.3)
        assert rig.node.overruns == 1  # the node agrees (it read the frame during this pause)
        newest_seen = max(iface._ready)
        fresh = iface.catch_up()
        assert fresh.tick == iface.tick == newest_seen + 1 > paused_at + 1 and not iface._ready
        scan = iface.exchange([3000, 1000])
        assert scan.tick == fresh.tick + 1 and iface.counters.late_commands == 1  # 50 ms to spare


class DivergingPlant:
    """The rig's own plant until its ``at``-th step, then NaN everywhere: a simulation that blew up."""

    def __init__(self, plant, at: int) -> None:
        self.plant, self.at, self.steps = plant, at, 0

    def step(self, dac, interval_s):
        self.steps += 1
        out = self.plant.step(dac, interval_s)
        return out * np.nan if self.steps >= self.at else out


def test_a_diverged_plant_faults_the_node_and_the_bench_stops_with_the_reason():
    """NaN readings are never sent as codes: the node faults at once (DACs safe, flag PLANT)
    and the bench's next exchange fails naming it, instead of timing out tick after tick."""
    with open_rig("demo", seed=0) as rig:
        iface, node = rig.iface, rig.node
        node.plant = DivergingPlant(node.plant, at=6)
        for _ in range(5):
            iface.exchange([3000, 1000])
        with pytest.raises(RigFault, match="flags WATCHDOG.PLANT; its plant diverged"):
            iface.exchange([3000, 1000])
        assert node.state == NodeState.FAULT and node.plant_error.startswith("ValueError")
        assert node.dac_out.tolist() == list(rig.profile.safe_codes)
        assert iface.counters.lost == 0  # the silence was read as the fault it is, not as lost frames


def test_a_stalled_realtime_node_slips_its_schedule_instead_of_bunching_the_missed_ticks():
    """A late wake of the node's own thread is counted as a slip, not charged to the bench.

    The node's clock is driven by hand (``now`` given to each tick) so the stall is exact: after
    a 4-interval stall the next tick is due one interval after the late one, so the bench's
    answer to the late scan, sent before that deadline, is on time (no overrun).
    """
    profile = load_profile("demo")
    node = RigNode(can.Bus(interface="virtual", channel="slip-test"), profile, make_plant(profile, 0))
    try:
        interval = 0.001
        node._on_command({"Opcode": int(Opcode.CLOCK_CFG), "ClockMode": int(ClockMode.REALTIME), "IntervalUs": 1000,
                          "Session": 0})
        node._on_command({"Opcode": int(Opcode.CLOCK_START), "Session": 0})
        due = node._next_tick_at
        node._realtime_tick(due + 0.1 * interval)  # a little late: on schedule
        assert (node.tick, node.slips) == (1, 0) and node._next_tick_at == pytest.approx(due + interval)
        stalled = due + 5 * interval  # four intervals late
        node._realtime_tick(stalled)
        assert (node.tick, node.slips) == (2, 1)
        assert node._next_tick_at == pytest.approx(stalled + interval)  # one tick, not four bunched
        node._on_dac(3, (3000, 1000, 0, 0))  # the bench's answer to scan 2, before the next deadline
        node._realtime_tick(stalled + interval)
        assert (node.tick, node.overruns, node.slips) == (3, 0, 1)
        assert node.dac_out.tolist()[:2] == [3000, 1000]
        node._on_dac(3, (2000, 1000, 0, 0))  # for a tick already taken: that is the bench's overrun
        assert node.overruns == 1
    finally:
        node.bus.shutdown()


def test_a_directory_named_like_a_profile_does_not_hide_it(tmp_path, monkeypatch):
    (tmp_path / "robot").mkdir()  # e.g. a folder of robot runs in the working directory
    monkeypatch.chdir(tmp_path)
    assert load_profile("robot").name == "robot"
    with pytest.raises(ProfileError, match="an existing profile file"):
        load_profile("robot/missing.toml")


def test_profile_errors_name_the_key(tmp_path):
    bad = tmp_path / "bad.toml"
    src = (profiles.HERE / "demo.toml").read_text()
    bad.write_text(src.replace("safe_code = 2048", "safe_code = 5000", 1))
    with pytest.raises(ProfileError, match=r"bad.toml: dac\[0\].safe_code"):
        load_profile(str(bad))
    bad.write_text(src.replace("[plant]", "[plant]\nbogus = 1"))
    with pytest.raises(BadValue, match="plant.bogus"):
        with open_rig(str(bad)):
            pass


@pytest.mark.parametrize("table,what", [([[2048, 5000]], "row 0 code 1"), ([[2048, 2048], [float("nan"), 0]], "row 1 code 0"),
                                        ([["a", "b"]], "numeric"), ([2048, 2048], "shape")])
def test_bad_stream_tables_are_refused_before_anything_is_sent(table, what):
    with open_rig("demo") as rig:
        with pytest.raises(BadValue, match=what):
            rig.iface.stream(table)
        assert rig.iface.counters.scans == 1  # only the scan of tick 0


def test_a_bench_that_stops_reading_for_a_while_does_not_take_the_node_for_dead():
    """A paused run reads nothing for longer than the heartbeat limit; the node's heartbeats
    queue up meanwhile, and the next exchange must dispatch them rather than report node loss."""
    with open_rig("demo") as rig:
        rig.iface.exchange([2048, 2048])
        time.sleep(0.8)  # the scenario itself (an operator's pause), not a synchronisation
        assert rig.iface.exchange([2100, 2000]).tick == 2
        assert rig.iface.counters.timeouts == 0


# --- the embedded transport's bus against python-can's own VirtualBus ------------------------

FRAMES = [
    can.Message(arbitration_id=0x201, data=bytes(range(8)), is_extended_id=False),
    can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02\x03", is_extended_id=True),
    can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=4, is_extended_id=False),
    can.Message(arbitration_id=0, is_error_frame=True, data=b"", is_extended_id=False),
    can.Message(arbitration_id=0x311, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
                error_state_indicator=True, is_extended_id=False),
    can.Message(arbitration_id=0x312, data=b"\xff" * 5, dlc=8, is_extended_id=False),  # dlc beyond the data
]
FIELDS = [f for f in can.Message.__slots__ if f not in ("__weakref__", "timestamp")]
BUSES = {"stock": lambda ch, **kw: can.Bus(interface="virtual", channel=ch, **kw), "copying": CopyingVirtualBus}


@pytest.mark.parametrize("sender", BUSES)
@pytest.mark.parametrize("frame", FRAMES, ids=lambda m: f"{m.arbitration_id:#x}")
def test_copying_bus_delivers_what_python_cans_virtual_bus_delivers(sender, frame):
    """Each kind of frame, sent by either bus, reaches a stock and a copying receiver with every
    field as python-can's deepcopy would give it, in a payload object of its own."""
    channel = f"copy-equiv-{sender}"
    tx = BUSES[sender](channel)
    receivers = {name: make(channel) for name, make in BUSES.items()}
    try:
        tx.send(frame)
        got = {name: bus.recv(1.0) for name, bus in receivers.items()}
        reference = copy.deepcopy(frame)  # what VirtualBus.send starts from
        reference.channel, reference.is_rx = channel, True
        for name, msg in got.items():
            assert msg is not None, f"{name} receiver heard nothing"
            assert {f: getattr(msg, f) for f in FIELDS} == {f: getattr(reference, f) for f in FIELDS}, name
            assert type(msg.data) is bytearray and msg.timestamp > frame.timestamp == 0.0  # stamped on sending
            assert msg.data is not frame.data
        assert got["stock"].data is not got["copying"].data
        if frame.data:
            frame_data = bytes(frame.data)
            frame.data[0] ^= 0xFF  # the sender reuses its message: nobody else must see that
            try:
                assert all(bytes(m.data) == frame_data for m in got.values())
            finally:
                frame.data[0] ^= 0xFF
    finally:
        for bus in (tx, *receivers.values()):
            bus.shutdown()
    assert channel not in can.interfaces.virtual.channels


def test_copying_bus_keeps_virtual_bus_options():
    """Own messages, preserved timestamps and a bounded queue behave as on python-can's bus."""
    frame = can.Message(timestamp=12.5, arbitration_id=0x201, data=bytes(8), is_extended_id=False)
    own = CopyingVirtualBus("copy-options", receive_own_messages=True, preserve_timestamps=True)
    small = CopyingVirtualBus("copy-options", rx_queue_size=1)
    try:
        own.send(frame, timeout=0.01)
        echo = own.recv(1.0)
        assert echo.timestamp == 12.5 and echo.is_rx is False and echo.data == frame.data
        assert small.recv(1.0).is_rx is True
        own.send(frame, timeout=0.01)
        with pytest.raises(can.CanOperationError):
            own.send(frame, timeout=0.01)  # ``small`` holds one frame and nobody reads it
    finally:
        own.shutdown()
        small.shutdown()
    with pytest.raises(can.CanOperationError):
        own.send(frame)


def test_the_embedded_transport_is_the_copying_bus():
    bus = drivers.open_bus("virtual:copy-transport")
    try:
        assert isinstance(bus, CopyingVirtualBus) and isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()
