"""Node ownership (issue 22, SPEC §14): a bench's session claims the node; any other bench is refused.

In-process first (two interfaces on one virtual channel with one node), then across processes:
a second `bench run play` started against a serving rig while a first one runs is refused with
exit 3, and the first run ends exactly as an undisturbed run with the same seed.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import can
import cantools
import pytest

import drivers
import virtual_rig.node
from bench.session import EmbeddedNode, rig_process
from drivers.errors import NodeInUse
from drivers.frames import DBC_PATH, NodeState
from drivers.profiles import load_profile

DEMO = load_profile("demo")


@pytest.fixture
def node():
    """A rig node serving the demo profile on a private virtual channel; yields the channel's URL."""
    url = "virtual:embedded-ownership"
    served = EmbeddedNode(url, DEMO, seed=2, faults=(), node=1)
    try:
        yield url, served.node
    finally:
        served.close()


def _started(iface) -> None:
    iface.mux.configure(["y0", "y1"])
    iface.clock.configure(0.01, "lockstep")
    iface.clock.start()


def test_a_second_bench_is_refused_by_name_and_the_owner_runs_on_undisturbed(node):
    url, rig = node
    with drivers.connect(url, DEMO) as owner, drivers.connect(url, DEMO) as other:
        _started(owner)
        assert owner.owns_node and rig.owner == owner.session
        before = [owner.exchange([2100 + i, 2048]).tick for i in range(5)]
        assert other.identify().node == 1  # reading is open to anyone
        for configure in (lambda: other.mux.configure(["y0"]), lambda: other.clock.configure(0.005, "realtime"),
                          other.clock.start, other.clock.stop, other.system.safe, other.system.reset,
                          lambda: other.system.watchdog(5)):
            with pytest.raises(NodeInUse, match=rf"node 1 is in use by another bench \(session {owner.session:#06x}\)"):
                configure()
        assert not other.owns_node and rig.state == NodeState.RUNNING and rig.mode.name == "LOCKSTEP"
        # The owner saw every refusal on the bus and takes none of them: its commands and ticks go on.
        after = [owner.exchange([2100, 2048]).tick for _ in range(5)]
        assert after == list(range(before[-1] + 1, before[-1] + 6))
        assert owner.mux.configure(["y0", "y1"]) == [31, 0, 1] and owner.dac.read()[:2] == (2100, 2048)
        assert owner.counters.lost == owner.counters.timeouts == 0
        owner.clock.stop()
        owner.close()  # releases the node
        assert rig.owner == 0
        _started(other)
        assert other.owns_node and rig.owner == other.session


def test_cantools_decodes_every_frame_of_a_claim_a_refusal_and_a_release(node):
    url, _ = node
    capture = can.Bus(interface="virtual", channel=url.split(":", 1)[1])  # a stock python-can listener
    try:
        with drivers.connect(url, DEMO) as owner, drivers.connect(url, DEMO) as other:
            _started(owner)
            owner.exchange([2100, 2048])
            with pytest.raises(NodeInUse):
                other.mux.configure(["y0"])
            owner.clock.stop()
        frames_seen = list(iter(lambda: capture.recv(timeout=0.0), None))
    finally:
        capture.shutdown()
    db = cantools.database.load_file(str(DBC_PATH))
    decoded = [(db.get_message_by_frame_id(m.arbitration_id).name, db.decode_message(m.arbitration_id, m.data))
               for m in frames_seen]
    commands = [d for name, d in decoded if name == "Command"]
    assert {d["Session"] for d in commands} == {owner.session, other.session}
    assert [d["Opcode"] for d in commands][-1] == "RELEASE"
    refused = [d for name, d in decoded if name == "Response" and d["RespOpcode"] == "REFUSED"]
    assert refused == [{"RespOpcode": "REFUSED", "Status": "IN_USE", "RefusedOpcode": 6, "Requester": other.session,
                        "Owner": owner.session}]


def test_an_owner_not_heard_from_for_the_lease_loses_its_claim(node, monkeypatch):
    url, rig = node
    with drivers.connect(url, DEMO) as owner, drivers.connect(url, DEMO) as other:
        owner.mux.configure(["y0"])
        with pytest.raises(NodeInUse):
            other.mux.configure(["y1"])
        monkeypatch.setattr(virtual_rig.node, "OWNER_LEASE_S", 0.0)  # the owner is now "not heard for the lease"
        assert other.mux.configure(["y1"]) == [31, 1] and rig.owner == other.session
        monkeypatch.undo()
        with pytest.raises(NodeInUse, match=f"{other.session:#06x}"):
            owner.clock.start()


def test_an_owner_that_polls_while_it_waits_keeps_its_claim(node, monkeypatch):
    url, rig = node
    with drivers.connect(url, DEMO) as owner, drivers.connect(url, DEMO) as other:
        owner.mux.configure(["y0"])
        heard = rig._owner_heard
        monkeypatch.setattr(drivers.interface, "OWNER_LEASE_S", 0.0)  # every poll is "a third of the lease" late
        while rig._owner_heard == heard:  # the node has taken the poll's STATUS
            owner.poll(0.01)
        monkeypatch.setattr(drivers.interface, "OWNER_LEASE_S", 3.0)
        with pytest.raises(NodeInUse):
            other.mux.configure(["y1"])


def test_a_tool_without_a_session_configures_only_a_free_node(node):
    url, rig = node
    with drivers.connect(url, DEMO, node=1) as tool:
        tool.session = 0  # a third-party sender that claims nothing (Session 0 in its frames)
        tool.mux.configure(["y0"])
        assert rig.owner == 0
        with drivers.connect(url, DEMO) as bench:
            bench.mux.configure(["y0"])
            with pytest.raises(NodeInUse):
                tool.clock.configure(0.01, "lockstep")


def _play(url: str, log, *extra: str, on_cue: bool = False) -> subprocess.Popen:
    """``bench run play`` in its own process; ``on_cue``: imported, it waits for a line on stdin to start."""
    args = ["run", "play", "--transport", url, "--json", "--quiet", "--out", str(log), *extra]
    # Building the parser imports what a run needs (the CLI imports lazily).
    cue = "import bench.runner, bench.session; build_parser(); sys.stdin.readline(); " if on_cue else ""
    code = f"import sys; from bench.cli import build_parser, main; {cue}sys.exit(main({args!r}))"
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _figures(result: dict) -> dict:
    """What a run's result says about the run itself (not where its log went)."""
    run = {key: result[key] for key in ("verdict", "cycles", "cycles_attempted", "ticks", "peak_error", "mean_error")}
    link = {key: result["link"][key] for key in ("frames_tx", "scans", "lost", "duplicate", "out_of_order",
                                                 "mux_slips", "timeouts")}
    return run | link


@pytest.mark.crossprocess
def test_a_second_bench_started_mid_run_is_refused_with_exit_3_and_the_first_run_is_unchanged(udp_url, tmp_path):
    cycles = ["--cycles", "20", "--seed", "4"]
    with rig_process("demo", udp_url, seed=3):
        first = _play(udp_url, tmp_path / "alone.mcap", *cycles)
        out, err = first.communicate(timeout=120)
    assert first.returncode == 0, err
    alone = json.loads(out)

    with rig_process("demo", udp_url, seed=3):
        # The second bench is started (imports done) first and let go mid-run: a run outlasts the imports.
        second = _play(udp_url, tmp_path / "second.mcap", "--cycles", "2", on_cue=True)
        first = _play(udp_url, tmp_path / "first.mcap", *cycles)
        with drivers.connect(udp_url, DEMO) as watcher:  # reads only: it claims nothing
            while True:  # until the first run is into its second cycle
                state, tick = watcher.system.status()
                if state == NodeState.RUNNING and tick >= 300:
                    break
                assert first.poll() is None, first.communicate()[1]
                watcher.poll(0.05)
        _, second_err = second.communicate("go\n", timeout=60)
        assert first.poll() is None, f"the first run ended before the second was refused: {second_err}"
        out, err = first.communicate(timeout=120)
    assert second.returncode == 3
    assert re.search(r"rig error: node 1 is in use by another bench \(session 0x[0-9a-f]{4}\)", second_err), second_err
    assert not (tmp_path / "second.mcap").exists()
    assert first.returncode == 0, err
    assert _figures(json.loads(out)) == _figures(alone)
