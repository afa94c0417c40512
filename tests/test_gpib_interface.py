"""`GpibInterface` against the Prologix-compatible rig over a real pty and real loopback TCP.

Same face as the CAN interface, same typed errors, same numbers: a seeded stream over GPIB
equals the same stream on the embedded CAN rig, because behind the controller it *is* that rig.
"""

from __future__ import annotations

import socket

import pytest

import drivers
from bench.session import open_rig
from drivers.errors import BadValue, FrameLost, LinkTimeout, MuxSlip, RigFault
from drivers.frames import NodeState
from drivers.gpib import GpibInterface, gpib_roundtrip_hz
from drivers.transports.gpib import PrologixPort
from virtual_rig.gpib_server import GpibServer
from drivers.profiles import load_profile
from virtual_rig.scpi_rig import ScpiRig

DEMO = load_profile("demo")
TABLE = [[2048 + 7 * i, 2048] for i in range(120)]


@pytest.fixture
def serve():
    """``serve(rig, ...)`` → (pty URL base, tcp URL base) for rigs at addresses 5, 6, …"""
    servers = []

    def start(*rigs: ScpiRig) -> tuple[str, str]:
        srv = GpibServer({5 + i: rig for i, rig in enumerate(rigs)})
        pty, port = srv.open_pty(), srv.open_tcp(0)
        srv.start()
        servers.append(srv)
        return f"gpib:{pty}", f"gpib:socket://127.0.0.1:{port}"

    yield start
    for srv in servers:
        srv.close()


def _started(iface) -> None:
    iface.mux.configure([a.name for a in DEMO.adcs])
    iface.clock.configure(DEMO.sample_interval_s, "lockstep")
    iface.clock.start()


@pytest.mark.parametrize("face", ["pty", "tcp", "tcp-binary"])
def test_a_seeded_gpib_stream_equals_the_embedded_can_rig(serve, face):
    with open_rig("demo", seed=11) as rig:
        embedded = [s.codes.tolist() for s in rig.iface.stream(TABLE).scans]
    pty, tcp = serve(ScpiRig(DEMO, seed=11))
    url = {"pty": f"{pty}?addr=5", "tcp": f"{tcp}?addr=5", "tcp-binary": f"{tcp}?addr=5&format=binary"}[face]
    with open_rig("demo", url) as rig:
        assert isinstance(rig.iface, GpibInterface) and rig.first_scan.tick == 0
        result = rig.iface.stream(TABLE, window=8)
        counters = rig.iface.counters
    assert [s.codes.tolist() for s in result.scans] == embedded and result.faults == []
    assert counters.scans == len(TABLE) + 1 and counters.lost == counters.mux_slips == counters.timeouts == 0


def test_the_device_face_matches_the_can_interface(serve):
    _, tcp = serve(ScpiRig(DEMO, seed=2))
    with drivers.connect(f"{tcp}?addr=5", DEMO) as iface:
        ident = iface.identify()
        assert (ident.node, ident.dac_count) == (1, len(DEMO.dacs))
        assert iface.mux.configure(["y0"]) == [31, 0] and [a.name for a in iface.channels] == ["y0"]
        iface.clock.configure(0.002, "lockstep")
        assert iface.interval_s == 0.002 and iface.clock.start().tick == 0
        scan = iface.dac.write([3000, 2048])
        assert scan.tick == 1 == iface.tick and scan.t == pytest.approx(0.002)
        assert iface.dac.read() == (3000, 2048, 2048, 2048)
        assert iface.system.status() == (NodeState.RUNNING, 1)
        iface.system.watchdog(0)
        iface.poll()
        assert iface.heartbeat.state == NodeState.RUNNING and iface.heartbeat_age() < 60
        iface.system.safe()
        assert iface.dac.read() == tuple(DEMO.safe_codes.tolist())
        iface.clock.stop()
        assert iface.tick is None
        with pytest.raises(BadValue, match="started clock"):
            iface.exchange([2048])
        iface.system.reset()
        assert iface.system.status()[1] == 0


def test_one_port_serves_two_addresses_through_per_address_handles(serve):
    pty, _ = serve(ScpiRig(DEMO, seed=1), ScpiRig(DEMO, seed=1))
    port = PrologixPort.open(pty.removeprefix("gpib:"))
    try:
        a, b = GpibInterface(port.device(5), DEMO), GpibInterface(port.device(6), DEMO)
        for iface in (a, b):
            _started(iface)
        for i in range(20):  # interleaved: every message re-addresses the controller
            sa = a.exchange([2048 + 30 * i, 2048])
            if i % 2 == 0:
                sb = b.exchange([2048, 2048])
        assert (sa.tick, sb.tick) == (20, 10) and a.counters.lost == b.counters.lost == 0
        assert a.dac.read()[0] == 2048 + 30 * 19 and b.dac.read()[0] == 2048
    finally:
        port.close()


def test_unknown_header_out_of_range_value_and_wrong_state_are_typed_errors(serve):
    pty, _ = serve(ScpiRig(DEMO))
    with drivers.connect(f"{pty}?addr=5", DEMO) as iface:
        with pytest.raises(RigFault, match="Undefined header") as unknown:
            iface.command("DAC:FROB 1")
        assert unknown.value.code == -113
        with pytest.raises(BadValue, match="Data out of range") as out_of_range:
            iface.command("CLOCK:INT 2.5")
        assert out_of_range.value.got == -222
        with pytest.raises(RigFault, match="Settings conflict"):
            iface.command("CLOCK:STEP")
        assert iface.command("SYST:ERR?") == '0,"No error"'  # each command starts on an empty queue


def _leave_an_error(tcp: str, address: int = 5) -> None:
    """Another client of the same instrument reads with nothing to say: -420 waits in the shared queue."""
    with socket.create_connection(("127.0.0.1", int(tcp.rsplit(":", 1)[1]))) as other:
        other.sendall(f"++addr {address}\n++read eoi\n++ver\n".encode())
        answer = b""
        while not answer.endswith(b"\n"):  # the controller's version: everything before it has run
            answer += other.recv(4096)


def test_an_error_another_client_left_is_drained_at_connect_and_never_blamed_on_this_bench(serve):
    _, tcp = serve(ScpiRig(DEMO))
    _leave_an_error(tcp)
    _leave_an_error(tcp)
    with drivers.connect(f"{tcp}?addr=5", DEMO) as iface:
        assert iface.stale_errors == ['-420,"Query UNTERMINATED"'] * 2
        _started(iface)
        _leave_an_error(tcp)  # between two commands of this bench
        iface.system.watchdog(0)
        assert iface.exchange([2100, 2048]).tick == 1
        with pytest.raises(BadValue, match="Data out of range"):  # an error this bench's command did cause
            iface.command("CLOCK:INT 2.5")


def test_a_wrong_address_is_a_link_timeout_not_a_hang(serve):
    _, tcp = serve(ScpiRig(DEMO))
    with pytest.raises(LinkTimeout, match="GPIB address 9"):  # nobody listens there: no answer to the format set-up
        drivers.connect(f"{tcp}?addr=9", DEMO, timeout_s=0.1)


def test_a_controller_that_does_not_answer_is_a_link_timeout(tmp_path):
    import socket

    with socket.create_server(("127.0.0.1", 0)) as silent:  # accepts, never answers ++ver
        with pytest.raises(LinkTimeout, match=r"\+\+ver"):
            drivers.connect(f"gpib:socket://127.0.0.1:{silent.getsockname()[1]}", DEMO, timeout_s=0.1)
    with pytest.raises(BadValue, match="gpib serial port"):
        drivers.connect(f"gpib:{tmp_path / 'no-such-device'}", DEMO)


def test_injected_mux_slip_and_lost_scan_are_detected_by_the_gpib_driver(serve):
    rig = ScpiRig(DEMO, seed=3, faults=["mux-slip:tick=5", "drop:tick=30"], timeout_s=0.05)
    pty, _ = serve(rig)
    with drivers.connect(f"{pty}?addr=5", DEMO) as iface:
        _started(iface)
        result = iface.stream(TABLE[:40], window=4)
        kinds = [type(f) for f in result.faults]
        assert MuxSlip in kinds and FrameLost in kinds
        slips = [f for f in result.faults if isinstance(f, MuxSlip)]
        assert slips[0].tick == 5 and all(s.tick <= 8 for s in slips)  # resynced after its message
        lost = [f for f in result.faults if isinstance(f, FrameLost)]
        assert [f.expected_tick for f in lost] == [30] and "Data corrupt or stale" in str(lost[0])
        assert iface.counters.mux_slips == len(slips) and iface.counters.resyncs == 1
        assert sum(s is not None for s in result.scans) == 40 - len(result.faults)
        assert iface.exchange([2048]).tick == 41  # the sequence carries on
    assert rig.node.fault_counts() == {"mux-slip": 1, "drop": 1}


def test_gpib_roundtrip_rate(serve, benchmark):
    _, tcp = serve(ScpiRig(DEMO))
    rate = benchmark.pedantic(gpib_roundtrip_hz, args=(f"{tcp}?addr=5", 500), rounds=1, iterations=1)
    assert rate > 0
    with pytest.raises(BadValue):
        gpib_roundtrip_hz("virtual", 10)


@pytest.mark.parametrize("face", ["pty", "tcp"])
def test_gpib_lockstep_exchange_rate(serve, benchmark, face):
    pty, tcp = serve(ScpiRig(DEMO))
    with drivers.connect(f"{pty if face == 'pty' else tcp}?addr=5", DEMO) as iface:
        _started(iface)
        benchmark.pedantic(lambda: [iface.exchange([2048 + i % 64, 2048]) for i in range(500)], rounds=1)
        assert iface.counters.lost == 0


def test_realtime_mode_runs_over_gpib_at_a_slow_enough_rate(serve):
    pty, _ = serve(ScpiRig(DEMO, seed=6))
    with drivers.connect(f"{pty}?addr=5", DEMO) as iface:
        iface.mux.configure(["y0", "y1"])
        iface.clock.configure(0.01, "realtime")
        iface.clock.start()
        ticks = [iface.exchange([2100, 2048]).tick for _ in range(10)]
        iface.clock.stop()
        assert ticks == list(range(1, 11)) and iface.counters.lost == 0
