"""The UDP link fuzzed from outside while a bench plays against a rig in another process.

A third party with a plain socket (no bus, no driver) sends to the group, and to
``[::1]:PORT``, at a fixed point of a lockstep `play` (the bench's 100th frame): random
datagrams, frames with our IDs and wrong lengths, wild values, replays of genuine frames, a
flood of 10 000 datagrams. Each case checks that no process ends, that every datagram that
is no frame of the link is counted (by the bench in its link counters, by the rig in the
errors its heartbeat reports, or by the kernel as a receive-buffer drop), and that nothing
bad is logged as good: where the junk can never become a frame, the run's samples are those
of an undisturbed run of the same seed (the embedded rig: `test_core_crossprocess.py` shows
the two agree); where it can (wild values), every logged sample passed the REF check.

Counts (tried, counted, crashed) are printed per case (``pytest -s``) for the campaign note.
"""

from __future__ import annotations

import itertools
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import drivers
from bench.cli import main
from bench.session import rig_process
from drivers.frames import NodeIds
from drivers.transports.udp_multicast import GroupBus, multicast_interface
from logs.verify import verify
from logs.verify import verify
from logs.reader import RunReader
from drivers.profiles import load_profile

pytestmark = pytest.mark.crossprocess

SEED = 5
ATTACK_AT_FRAME = 100
IDS = NodeIds(1)
BENCH_SIDE = [IDS.heartbeat, IDS.response, *(IDS.adc_base | b for b in range(2))]  # the demo scans 2 blocks
RIG_SIDE = [IDS.command, IDS.dac]
_runs = itertools.count()


def _classic(fid: int, data: bytes) -> bytes:
    return pack_message(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


NOT_A_FRAME = st.one_of(
    st.binary(max_size=64),                                                          # random bytes
    st.builds(lambda fid, data: pack_message(can.Message(arbitration_id=fid, data=data, is_fd=True,
                                                         is_extended_id=False)),
              st.sampled_from(BENCH_SIDE + RIG_SIDE), st.binary(min_size=9, max_size=64)),  # CAN FD, our IDs
    st.builds(lambda fid, data: pack_message(can.Message(arbitration_id=fid, data=data, is_extended_id=True)),
              st.sampled_from(BENCH_SIDE + RIG_SIDE), st.binary(max_size=8)),            # 29-bit, our IDs
)
SHORT_FOR_BENCH = st.builds(_classic, st.sampled_from(BENCH_SIDE), st.binary(max_size=7))
SHORT_FOR_RIG = st.builds(_classic, st.sampled_from(RIG_SIDE), st.binary(max_size=7))


class Attacker:
    """A plain IPv6 UDP socket sending to the group (and to ``[::1]``) on the link's interface."""

    def __init__(self, url: str) -> None:
        group, _, port = url.partition(":")[2].partition("@")
        self.group, self.port = group, int(port)
        self.sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        self.sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, multicast_interface())
        self.sent = 0

    def send(self, payload: bytes, unicast_too: bool = True) -> None:
        self.sock.sendto(payload, (self.group, self.port, 0, multicast_interface()))
        if unicast_too:
            self.sock.sendto(payload, ("::1", self.port))  # never reaches a socket bound to the group
        self.sent += 1

    def close(self) -> None:
        self.sock.close()


def _socket_drops(bus: GroupBus) -> int:
    """Datagrams the kernel dropped at ``bus``'s receiving socket (/proc/net/udp6, by inode).

    The count holds both the bus's own frames, which its socket filter drops by design, and
    datagrams that found the receive buffer full.
    """
    inode = os.fstat(bus.fileno()).st_ino
    for line in Path("/proc/net/udp6").read_text().splitlines()[1:]:
        fields = line.split()
        if int(fields[9]) == inode:
            return int(fields[12])
    raise LookupError(f"no socket of inode {inode} in /proc/net/udp6")


def _rcvbuf_errors() -> int:
    """Datagrams dropped for a full receive buffer, every UDP/IPv6 socket of this network namespace."""
    for line in Path("/proc/net/snmp6").read_text().splitlines():
        name, value = line.split()
        if name == "Udp6RcvbufErrors":
            return int(value)
    raise LookupError("no Udp6RcvbufErrors in /proc/net/snmp6")


def _attacked_run(url, tmp_path, capsys, monkeypatch, attack, cycles=2):
    """A cross-process `play` with ``attack(bench_bus)`` called at the bench's `ATTACK_AT_FRAME`th frame.

    Returns (exit code, result or None, stderr, log path, rig alive, rig's reported errors,
    datagrams dropped at the bench's socket for a full buffer).
    """
    sent, seen = 0, {}
    real_send, real_shutdown = GroupBus.send, GroupBus.shutdown

    def send_then_attack(bus, msg, timeout=None):
        nonlocal sent
        real_send(bus, msg, timeout)
        sent += 1
        if sent == ATTACK_AT_FRAME:
            seen["bench"] = bus
            attack(bus)

    def shutdown_counting_drops(bus):
        if bus is seen.get("bench"):
            seen["drops"] = _socket_drops(bus)
        real_shutdown(bus)

    log = tmp_path / f"attacked-{next(_runs)}.mcap"
    with rig_process("demo", url, seed=SEED) as proc:
        with monkeypatch.context() as patch:
            patch.setattr(GroupBus, "send", send_then_attack)
            patch.setattr(GroupBus, "shutdown", shutdown_counting_drops)
            code = main(["run", "play", "--transport", url, "--cycles", str(cycles), "--out", str(log), "--json",
                         "--quiet", "--max-cycles", str(cycles + 3)])
        out, err = capsys.readouterr()
        alive = proc.poll() is None
        with drivers.connect(url, load_profile("demo")) as probe:
            probe.poll(0.25)
            rig_errors = probe.heartbeat.errors if probe.heartbeat else None
    result = json.loads(out) if out else None
    # Of the drops at the bench's socket, its own frames (one per frame sent) are the filter's.
    full_buffer = seen["drops"] - result["link"]["frames_tx"] if result and "drops" in seen else None
    return code, result, err, log, alive, rig_errors, full_buffer


@pytest.fixture(scope="module")
def undisturbed(tmp_path_factory):
    """The samples of an undisturbed 2-cycle play of seed `SEED` (the embedded rig), as columns."""
    log = tmp_path_factory.mktemp("baseline") / "baseline.mcap"
    assert main(["run", "play", "--cycles", "2", "--seed", str(SEED), "--out", str(log), "--quiet"]) == 0
    with RunReader(log) as reader:
        return reader.samples()


def _same_samples(log: Path, baseline: dict[str, np.ndarray]) -> bool:
    with RunReader(log) as reader:
        got = reader.samples()
    return set(got) == set(baseline) and all(np.array_equal(got[k], baseline[k]) for k in baseline)


def _report(capsys, case: str, tried: int, counted: int, crashed: int) -> None:
    with capsys.disabled():
        print(f"\nfuzz-link {case}: tried {tried}, counted {counted}, crashed {crashed}")


# Each example starts a rig process: few examples, and no shrinking (minutes per failure otherwise).
FUZZ = settings(max_examples=4, deadline=None, derandomize=True, phases=[Phase.explicit, Phase.generate],
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@FUZZ
@given(junk=st.lists(st.one_of(NOT_A_FRAME, SHORT_FOR_BENCH, SHORT_FOR_RIG), min_size=1, max_size=30))
def test_datagrams_that_are_no_frame_are_counted_on_both_sides_and_change_nothing(junk, udp_url, tmp_path, capsys,
                                                                                   monkeypatch, undisturbed):
    attacker = Attacker(udp_url)
    try:
        code, result, err, log, alive, rig_errors, _ = _attacked_run(
            udp_url, tmp_path, capsys, monkeypatch, lambda bus: [attacker.send(p) for p in junk])
    finally:
        attacker.close()
    assert alive and code == 0, err
    short_for_bench = sum(_is_short(p, BENCH_SIDE) for p in junk)
    short_for_rig = sum(_is_short(p, RIG_SIDE) for p in junk)
    not_frames = len(junk) - short_for_bench - short_for_rig
    assert result["link"]["bad_frames"] == not_frames + short_for_bench
    assert rig_errors == not_frames + short_for_rig
    assert _same_samples(log, undisturbed), "junk changed what was logged"
    # Per receiver: a datagram that is no frame reaches both; a short frame only concerns its addressee.
    _report(capsys, "no-frame", 2 * not_frames + short_for_bench + short_for_rig,
            result["link"]["bad_frames"] + rig_errors, 0)


def _is_short(payload: bytes, ids: list[int]) -> bool:
    """Whether ``payload`` is a classic frame on one of ``ids`` shorter than 8 bytes."""
    try:
        msg = unpack_message(payload, check=True)
    except Exception:
        return False
    return not (msg.is_fd or msg.is_extended_id or msg.is_remote_frame) and msg.arbitration_id in ids and msg.dlc < 8


# Forged commands are left out: whether a node obeys a configuration frame from a bench other
# than its owner is node ownership's business (a forged CLOCK_STOP stalls a run for minutes of
# timeouts without it).
WILD = st.builds(_classic, st.sampled_from([*BENCH_SIDE, IDS.dac]), st.binary(min_size=8, max_size=8))


@FUZZ
@given(junk=st.lists(WILD, min_size=1, max_size=20))
def test_wild_values_on_our_ids_end_no_process_and_no_bad_scan_is_logged(junk, udp_url, tmp_path, capsys,
                                                                          monkeypatch):
    """8-byte frames of random content on the node's scan, heartbeat, response and DAC IDs: a
    plausible forgery is not told from the node (classic CAN has no sender), so the run may
    repeat cycles or fail, but never crashes, and only scans that passed the REF check are logged."""
    attacker = Attacker(udp_url)
    try:
        code, result, err, log, alive, rig_errors, _ = _attacked_run(
            udp_url, tmp_path, capsys, monkeypatch, lambda bus: [attacker.send(p, unicast_too=False) for p in junk])
    finally:
        attacker.close()
    assert alive and code in (0, 1), err
    assert result["verdict"] in ("ok", "fault", "cycle-limit")
    profile = load_profile("demo")
    with RunReader(log) as reader:
        refs = reader.samples().get("ref", np.array([]))
    assert np.all(np.abs(refs - profile.ref_code) <= profile.ref_tolerance)
    link = result["link"]
    noticed = sum(link[k] for k in ("bad_frames", "duplicate", "out_of_order", "lost", "mux_slips", "resyncs"))
    _report(capsys, "wild-values", len(junk), noticed + (rig_errors or 0), 0)


def test_replayed_frames_are_counted_as_duplicates_and_never_logged_twice(udp_url, tmp_path, capsys, monkeypatch,
                                                                           undisturbed):
    """The last 40 frames on the group, captured by a listener and sent again at once."""
    listener = drivers.open_bus(udp_url)
    replayed = []

    def replay(bus):
        frames = list(iter(lambda: listener.recv(0.0), None))[-40:]
        for msg in frames:
            listener.send(msg)
        replayed.extend(frames)

    try:
        code, result, err, log, alive, _, _ = _attacked_run(udp_url, tmp_path, capsys, monkeypatch, replay)
    finally:
        listener.shutdown()
    assert alive and code == 0, err
    adc = [m for m in replayed if m.arbitration_id & 0x7F8 == IDS.adc_base]
    assert adc, "the replay held scan frames"
    link = result["link"]
    assert link["duplicate"] + link["out_of_order"] == len(adc)
    assert _same_samples(log, undisturbed)
    _report(capsys, "duplicates", len(replayed), link["duplicate"] + link["out_of_order"], 0)


def test_a_flood_of_ten_thousand_datagrams_in_a_second_is_counted_or_dropped_and_the_run_completes(
        udp_url, tmp_path, capsys, monkeypatch):
    attacker = Attacker(udp_url)
    flood = [b"garbage!" + i.to_bytes(4, "little") for i in range(10_000)]
    took = {}

    def flood_it(bus):
        start = time.perf_counter()
        for payload in flood:
            attacker.send(payload, unicast_too=False)
        took["s"] = time.perf_counter() - start

    rcvbuf_before = _rcvbuf_errors()
    try:
        code, result, err, log, alive, rig_errors, bench_drops = _attacked_run(
            udp_url, tmp_path, capsys, monkeypatch, flood_it)
    finally:
        attacker.close()
    # The kernel's count is of the whole namespace (bench, rig, any other full socket meanwhile).
    full_buffers = _rcvbuf_errors() - rcvbuf_before
    with capsys.disabled():
        print(f"\nflood: 10 000 datagrams sent in {took['s']:.3f} s")
    assert alive, err  # the rig serves on
    bad = result["link"]["bad_frames"]
    if code != 0:
        # On a loaded host the rig's Python loop can spend over a second on the flood, and its
        # heartbeat then goes quiet: the bench declaring the node lost and stopping safely is
        # the right answer to that, not a crash. Datagrams that arrive after the run ended are
        # nobody's to count, so only the bound holds.
        assert code == 1 and "node 1 lost" in result["reason"], err
        assert bad <= len(flood) and verify(str(log))["ok"]
        return
    # Each datagram is counted by the bench or dropped by the kernel at the bench's full socket
    # (where a genuine frame may be dropped too: the bench then resends or repeats the cycle).
    assert bad <= len(flood) <= bad + bench_drops
    assert rig_errors is not None and rig_errors <= len(flood) <= rig_errors + full_buffers
    _report(capsys, "flood", 2 * len(flood), bad + rig_errors + full_buffers, 0)


def test_a_second_bench_started_mid_run_ends_no_process(udp_url, tmp_path, capsys, monkeypatch):
    """A second `bench run play` on the same group, started at the first's 100th frame: whatever
    either run's verdict (node ownership decides who may configure the node), neither bench nor
    the rig ends with a traceback, and the rig serves on."""
    second = {}

    def start_second(bus):
        second["proc"] = subprocess.Popen(
            [sys.executable, "-m", "bench", "run", "play", "--transport", udp_url, "--cycles", "1", "--quiet",
             "--out", str(tmp_path / "second.mcap")], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)

    code, result, err, _, alive, _, _ = _attacked_run(udp_url, tmp_path, capsys, monkeypatch, start_second,
                                                           cycles=3)
    _, second_err = second["proc"].communicate(timeout=120)
    assert alive and code in (0, 1) and "Traceback" not in err, err
    assert second["proc"].returncode in (0, 1, 3) and "Traceback" not in second_err, second_err
    _report(capsys, "second-bench", 1, 1, 0)
