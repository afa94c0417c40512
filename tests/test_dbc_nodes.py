"""The DBC of every node id, generated from bench.dbc, decodes that node's frames."""

from __future__ import annotations

import json

import can
import cantools
import pytest

import bench.session
from bench.cli import main
from drivers import frames
from drivers.dbc import node_database, node_frame_id
from drivers.frames import NodeIds


def test_a_node_3_run_captured_on_the_bus_decodes_frame_for_frame_with_its_generated_dbc(tmp_path, capsys,
                                                                                          monkeypatch):
    channel = "embedded-dbc-capture"
    monkeypatch.setattr(bench.session, "embedded_url", lambda transport: f"virtual:{channel}")
    dbc_file = tmp_path / "node3.dbc"
    assert main(["dbc", "--node", "3", "--out", str(dbc_file)]) == 0
    capture = can.Bus(interface="virtual", channel=channel)  # python-can's stock bus: a listener like any tool's
    try:
        code = main(["run", "play", "--node", "3", "--cycles", "2", "--json", "--quiet"])
        captured = list(iter(lambda: capture.recv(0.0), None))
    finally:
        capture.shutdown()
    assert code == 0 and json.loads(capsys.readouterr().out)["verdict"] == "ok"
    database = cantools.database.load_file(str(dbc_file))
    decoded = [database.decode_message(m.arbitration_id, bytes(m.data)) for m in captured]
    assert len(decoded) == len(captured) > 500
    assert {database.get_message_by_frame_id(m.arbitration_id).name for m in captured} >= {
        "Heartbeat", "Command", "Response", "DacUpdate", "AdcScan0"}
    node1 = frames.database()  # node 1's IDs are not node 3's: the template alone decodes none of them
    assert not any(m.arbitration_id in {msg.frame_id for msg in node1.messages} for m in captured)


@pytest.mark.parametrize("node", range(1, 16))
def test_every_node_gets_every_template_message_at_its_own_ids(node):
    template, database, ids = frames.database(), node_database(node), NodeIds(node)
    assert [m.name for m in database.messages] == [m.name for m in template.messages]
    for msg, original in zip(database.messages, template.messages):
        assert [s.name for s in msg.signals] == [s.name for s in original.signals]
        assert msg.frame_id == node_frame_id(original.frame_id, node)
    assert database.get_message_by_name("Heartbeat").frame_id == ids.heartbeat
    assert database.get_message_by_name("Command").frame_id == ids.command
    assert database.get_message_by_name("Response").frame_id == ids.response
    assert database.get_message_by_name("DacUpdate").frame_id == ids.dac
    assert [database.get_message_by_name(f"AdcScan{b}").frame_id for b in range(8)] == [
        ids.adc_base | b for b in range(8)]
    command = {"Opcode": 8, "WatchdogTicks": 77, "Session": 0x5eed}
    frame_id, data = frames.encode("Command", command, node)  # the bench's own coder agrees with the file
    assert database.decode_message(frame_id, data, decode_choices=False) == command


@pytest.mark.parametrize("node", ["0", "16"])
def test_a_node_id_outside_1_to_15_is_refused_in_one_line(node, capsys):
    assert main(["dbc", "--node", node]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"bench: error: node id: got {node}, expected 1..15"


def test_a_node_id_that_is_no_integer_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["dbc", "--node", "x"])
    assert exit_.value.code == 2 and "--node" in capsys.readouterr().err


def test_dbc_json_lists_the_nodes_messages_with_their_frame_ids(capsys):
    assert main(["dbc", "--node", "3", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    ids = NodeIds(3)
    by_name = {m["name"]: m for m in listed["messages"]}
    assert listed["node"] == 3 and listed["file"] is None
    assert by_name["Heartbeat"]["frame_id"] == ids.heartbeat and by_name["Command"]["frame_id"] == ids.command
    assert "State" in by_name["Heartbeat"]["signals"]
