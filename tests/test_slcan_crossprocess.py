"""The rig as an slcan USB-CAN adapter on a pty, opened by python-can's own, unmodified ``slcan`` interface."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

import can
import pytest

from bench.cli import main
from bench.session import _announced_url, _stop_process
from virtual_rig.slcan_server import SlcanPtyBus

# sleep_after_open: python-can waits 2 s for a USB adapter to boot; a pty needs none.
OPTIONS = "?bitrate=1000000&sleep_after_open=0"


@contextmanager
def slcan_rig_process(seed: int = 0) -> Iterator[str]:
    """``bench rig serve --slcan pty`` in its own process; yields the ``slcan:`` URL it announces."""
    proc = subprocess.Popen([sys.executable, "-m", "bench", "rig", "serve", "--rig", "demo", "--slcan", "pty",
                             "--seed", str(seed)], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    try:
        yield _announced_url(proc, 20.0)
    finally:
        _stop_process(proc)


@pytest.mark.crossprocess
def test_play_runs_three_cycles_through_python_cans_slcan_interface_against_a_rig_process(tmp_path, capsys):
    with slcan_rig_process(seed=3) as url:
        assert url.startswith("slcan:/dev/")
        log = tmp_path / "slcan.mcap"
        code = main(["run", "play", "--transport", url + OPTIONS, "--cycles", "3", "--out", str(log),
                     "--json", "--quiet"])
        out, err = capsys.readouterr()
    assert code == 0, err
    result = json.loads(out)
    assert result["verdict"] == "ok" and result["cycles"] == 3
    assert result["ticks"] == 753 and result["link"]["lost"] == result["link"]["mux_slips"] == 0


@pytest.fixture
def adapter() -> Iterator[tuple[SlcanPtyBus, can.BusABC]]:
    """An adapter and python-can's slcan bus on its pty, opened at 500 kbit/s."""
    rig_side = SlcanPtyBus()
    host = can.Bus(interface="slcan", channel=rig_side.path, bitrate=500_000, sleep_after_open=0)
    # The host wrote its open sequence (C, S6, an empty data-bitrate code, O) without waiting for
    # answers; the adapter carries it out as it reads the pty.
    for _ in range(10):
        if rig_side.is_open:
            break
        rig_side.recv(timeout=0.2)
    yield rig_side, host
    host.shutdown()
    rig_side.shutdown()


def test_the_host_opens_the_adapter_at_its_bitrate_and_reads_version_and_serial(adapter):
    rig_side, host = adapter
    assert rig_side.is_open and rig_side.bitrate == 500_000
    reader = threading.Thread(target=rig_side.recv, args=(0.5,), daemon=True)
    reader.start()  # the adapter answers V and N while its node waits for a frame
    assert host.get_version(timeout=2) == (10, 13)
    reader.join()
    reader = threading.Thread(target=rig_side.recv, args=(0.5,), daemon=True)
    reader.start()
    assert host.get_serial_number(timeout=2) == "B001"
    reader.join()


def test_frames_cross_the_adapter_both_ways_bit_for_bit(adapter):
    rig_side, host = adapter
    host.send(can.Message(arbitration_id=0x201, data=bytes.fromhex("0100ff0fa55a0001"), is_extended_id=False))
    host.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True))
    got = [rig_side.recv(timeout=2), rig_side.recv(timeout=2)]
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
        (0x201, False, bytes.fromhex("0100ff0fa55a0001")), (0x1ABCDE, True, b"")]
    rig_side.send(can.Message(arbitration_id=0x311, data=bytes.fromhex("0700123456789abc"), is_extended_id=False))
    back = host.recv(timeout=2)
    assert (back.arbitration_id, bytes(back.data), back.dlc) == (0x311, bytes.fromhex("0700123456789abc"), 8)


def test_a_closed_adapter_passes_no_frames_and_answers_bad_commands_with_bel():
    bus = SlcanPtyBus()
    try:
        assert bus.command("t1232ABCD") == b"\a"  # not open yet
        assert bus.command("S9") == b"\a" and bus.command("X") == b"\a"
        assert bus.command("S4") == b"\r" and bus.bitrate == 125_000
        assert bus.command("O") == b"\r" and bus.command("O") == b"\a"
        assert bus.command("S8") == b"\a"  # bitrate only while closed
        assert bus.command("t1232ABC") == b"\a"  # two data bytes announced, one and a half sent
        assert bus.command("t1232ABCD") == b"z\r"
        assert bus.recv(timeout=0).arbitration_id == 0x123
        assert bus.command("C") == b"\r"
        bus.send(can.Message(arbitration_id=0x81, data=b"\0" * 8, is_extended_id=False))
        slave = os.open(bus.path, os.O_RDONLY | os.O_NONBLOCK)
        try:
            with pytest.raises(BlockingIOError):
                os.read(slave, 64)  # the closed channel sent nothing to the host
        finally:
            os.close(slave)
    finally:
        bus.shutdown()


def test_a_host_that_stops_reading_costs_counted_overruns_never_a_stalled_node():
    bus = SlcanPtyBus()
    try:
        bus.command("O")
        for _ in range(2000):  # ~42 kB of slcan lines, more than a pty buffers
            bus.send(can.Message(arbitration_id=0x301, data=b"\1" * 8, is_extended_id=False))
        assert bus.overruns > 0
        assert bus.command("F") == b"F08\r"
    finally:
        bus.shutdown()
