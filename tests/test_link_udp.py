"""The UDP multicast link from outside: what it binds, who it hears, and garbage on it."""

from __future__ import annotations

import json
import socket
import subprocess

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message

import drivers
from bench.cli import main
from bench.session import rig_process
from drivers.transports import udp_multicast
from drivers.transports.udp_multicast import GroupBus, default_group, multicast_interface
from logs.reader import RunReader
from drivers.profiles import load_profile

pytestmark = pytest.mark.crossprocess

GARBAGE = b"garbage!"


def _group_port(url: str) -> tuple[str, int]:
    group, _, port = url.partition(":")[2].partition("@")
    return group, int(port)


def _send_raw(payload: bytes, group: str, port: int) -> None:
    """One datagram to ``[::1]:port`` and one to the group, from a socket of no bus."""
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as raw:
        raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        raw.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, multicast_interface())
        raw.sendto(payload, ("::1", port))
        raw.sendto(payload, (group, port, 0, multicast_interface()))


def _listening_on(port: int) -> list[str]:
    """Local addresses of the UDP sockets listening on ``port`` (``ss -lun``)."""
    out = subprocess.run(["ss", "-Hlun", f"sport = :{port}"], capture_output=True, text=True, check=True).stdout
    return [line.split()[3] for line in out.splitlines()]


def test_a_serving_rig_binds_its_group_only_never_a_wildcard(udp_url):
    group, port = _group_port(udp_url)
    with rig_process("demo", udp_url, seed=1):
        bench_bus = drivers.open_bus(udp_url)
        try:
            bound = _listening_on(port)
        finally:
            bench_bus.shutdown()
    assert len(bound) == 2  # the rig's and the bench's receiving sockets; sending sockets are not listening
    assert all(addr.startswith(f"[{group}]%") for addr in bound), bound
    assert not any(addr.startswith(("*", "0.0.0.0", "[::]")) for addr in bound)


def test_garbage_to_loopback_and_to_the_group_mid_run_is_counted_and_the_run_passes(udp_url, tmp_path, capsys,
                                                                                   monkeypatch):
    """The issue's attack, sent while the bench plays: on the 100th frame the bench sends."""
    group, port = _group_port(udp_url)
    sent = 0
    real_send = GroupBus.send

    def send_then_attack(self, msg, timeout=None):
        nonlocal sent
        real_send(self, msg, timeout)
        sent += 1
        if sent == 100:
            _send_raw(GARBAGE, group, port)

    monkeypatch.setattr(GroupBus, "send", send_then_attack)
    log = tmp_path / "garbage.mcap"
    with rig_process("demo", udp_url, seed=3) as proc:
        code = main(["run", "play", "--transport", udp_url, "--cycles", "2", "--out", str(log), "--json", "--quiet"])
        out, err = capsys.readouterr()
        assert proc.poll() is None, "the rig survived"
        monkeypatch.undo()
        with drivers.connect(udp_url, load_profile("demo")) as probe:  # what the rig reports of it
            probe.poll(0.25)
            rig_errors = probe.heartbeat.errors
    assert code == 0, err
    result = json.loads(out)
    assert sent > 100 and result["verdict"] == "ok" and result["cycles"] == 2
    assert result["link"]["bad_frames"] == 1  # the unicast never reached a socket; the group's did
    with RunReader(log) as reader:
        assert reader.messages("/bus/stats")[-1]["bad_frames"] == 1
    assert rig_errors == 1


def test_groups_sharing_a_port_do_not_hear_each_other(udp_url):
    group, port = _group_port(udp_url)
    mine, neighbour = drivers.open_bus(udp_url), drivers.open_bus(f"udp_multicast:ff11::4243@{port}")
    other_port = drivers.open_bus(f"udp_multicast:{group}@{port + 1}")
    try:
        neighbour.send(can.Message(arbitration_id=0x181, data=b"x", is_extended_id=False))
        other_port.send(can.Message(arbitration_id=0x182, data=b"y", is_extended_id=False))
        mine_peer = drivers.open_bus(udp_url)
        mine_peer.send(can.Message(arbitration_id=0x183, data=b"z", is_extended_id=False))
        mine_peer.shutdown()
        assert mine.recv(1.0).arbitration_id == 0x183
        assert mine.recv(0.0) is None
    finally:
        for bus in (mine, neighbour, other_port):
            bus.shutdown()


@pytest.mark.parametrize("payload", [
    GARBAGE, b"", b"\xc1" * 9, bytes(range(256)) * 20,               # not msgpack / longer than python-can reads
    pack_message(can.Message(arbitration_id=0x181, data=bytes(12), is_fd=True, is_extended_id=False)),
    pack_message(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True)),
    pack_message(can.Message(arbitration_id=0x181, is_remote_frame=True, is_extended_id=False)),
    b"\x81\xa9timestamp\xa3bad",                                        # msgpack, but no Message
], ids=["garbage", "empty", "msgpack-reserved", "oversize", "fd", "extended", "remote", "bad-field"])
def test_a_datagram_that_is_no_classic_frame_is_counted_and_dropped(udp_url, payload):
    group, port = _group_port(udp_url)
    bus = drivers.open_bus(udp_url)
    dropped = []
    drivers.transports.on_bad_frame(bus, lambda: dropped.append(1))
    try:
        _send_raw(payload, group, port)
        _send_raw(pack_message(can.Message(arbitration_id=0x181, data=b"ok", is_extended_id=False)), group, port)
        assert bus.recv(1.0).data == b"ok"  # the bad one came first and was dropped
        assert bus.bad_frames == len(dropped) == 1
    finally:
        bus.shutdown()


def test_python_cans_wire_format_is_kept(udp_url):
    """A datagram as python-can's stock bus packs it is a frame to ours."""
    group, port = _group_port(udp_url)
    bus = drivers.open_bus(udp_url)
    try:
        _send_raw(pack_message(can.Message(arbitration_id=0x311, data=b"stock", is_extended_id=False)), group, port)
        msg = bus.recv(1.0)
        assert (msg.arbitration_id, bytes(msg.data), bus.bad_frames) == (0x311, b"stock", 0)
    finally:
        bus.shutdown()


def test_no_group_means_the_users_own_group():
    assert default_group(1000) != default_group(1001)
    assert default_group(1000) == "ff11:6869:6c62::3e8"
    bus = udp_multicast.open_bus("@41998")
    try:
        assert (bus.group, bus.port) == (default_group(), 41998)
    finally:
        bus.shutdown()
