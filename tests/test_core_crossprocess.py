"""The rig in its own process: interface-local UDP multicast here, SocketCAN where the kernel has it."""

from __future__ import annotations

import json
import os
from pathlib import Path

import can
import pytest

import drivers
from bench.cli import main
from bench.session import open_rig, rig_process
from drivers.transports.socketcan import kernel_has_can

pytestmark = pytest.mark.crossprocess


def _play_against(url, tmp_path, capsys, extra=()):
    log = tmp_path / "cross.mcap"
    code = main(["run", "play", "--transport", url, "--cycles", "2", "--out", str(log), "--json", "--quiet", *extra])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


def test_play_completes_against_a_rig_in_another_process_over_udp_multicast(udp_url, tmp_path, capsys):
    with rig_process("demo", udp_url, seed=3) as proc:
        result = _play_against(udp_url, tmp_path, capsys)
        assert proc.poll() is None, "the rig process is still serving"
    assert result["verdict"] == "ok" and result["cycles"] == 2 and result["transport"] == udp_url
    assert "injected" not in result  # no embedded node was involved
    assert result["link"]["lost"] == 0 and result["ticks"] == 502


def test_cross_process_lockstep_matches_the_embedded_rig(udp_url):
    table = [[2048 + 7 * i, 2048] for i in range(120)]
    with open_rig("demo", seed=11) as rig:
        embedded = [s.codes.tolist() for s in rig.iface.stream(table).scans]
    with rig_process("demo", udp_url, seed=11), open_rig("demo", udp_url, seed=11) as rig:
        remote = [s.codes.tolist() for s in rig.iface.stream(table).scans]
    assert remote == embedded


def test_a_udp_bus_hears_every_member_of_its_group_but_not_itself(udp_url):
    """Every other bus of the group hears a frame; the sender never gets its own back (the
    kernel loops every datagram back to the sender's socket; ours drops them there)."""
    ours, other, third = drivers.open_bus(udp_url), drivers.open_bus(udp_url), drivers.open_bus(udp_url)
    try:
        ours.send(can.Message(arbitration_id=0x201, data=b"ours", is_extended_id=False))
        assert other.recv(1.0).arbitration_id == third.recv(1.0).arbitration_id == 0x201
        third.send(can.Message(arbitration_id=0x311, data=b"third", is_extended_id=False))
        # Had ours heard its own 0x201, that frame would come first.
        assert ours.recv(1.0).arbitration_id == other.recv(1.0).arbitration_id == 0x311
        other.send(can.Message(arbitration_id=0x181, data=b"other", is_extended_id=False))
        assert ours.recv(1.0).arbitration_id == third.recv(1.0).arbitration_id == 0x181
        assert ours.recv(0.0) is None and other.recv(0.0) is None and third.recv(0.0) is None
    finally:
        for bus in (ours, other, third):
            bus.shutdown()


def _vcan0_up() -> bool:
    return kernel_has_can() and Path("/sys/class/net/vcan0").exists()


@pytest.mark.socketcan
@pytest.mark.skipif(not _vcan0_up(), reason="the kernel has no AF_CAN socket or no vcan0 interface here "
                                             "(needs: modprobe vcan; ip link add dev vcan0 type vcan; ip link set up vcan0)")
def test_play_over_socketcan_vcan0(tmp_path, capsys):
    node = 2 + os.getpid() % 13  # a node id of its own, in case vcan0 is shared
    # Under user-mode Linux a rig process's first answer can take over 20 s (seen in CI).
    with rig_process("demo", "socketcan:vcan0", node=node, ready_timeout_s=120.0):
        result = _play_against("socketcan:vcan0", tmp_path, capsys, ["--node", str(node)])
    assert result["verdict"] == "ok" and result["link"]["lost"] == 0
