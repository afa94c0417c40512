"""`bench run play` over GPIB against `bench rig serve --gpib …` in another process (pty and loopback TCP)."""

from __future__ import annotations

import json
import socket

import pytest

from bench.cli import main
from bench.session import gpib_rig_process

pytestmark = pytest.mark.crossprocess


@pytest.mark.parametrize("where", ["tcp:0", "pty"])
def test_play_runs_two_cycles_over_gpib_against_a_rig_in_another_process(where, tmp_path, capsys):
    with gpib_rig_process("demo", where, seed=3, addr=7) as url:
        assert url.startswith("gpib:socket://127.0.0.1:" if where != "pty" else "gpib:/dev/")
        assert url.endswith("?addr=7")
        log = tmp_path / "gpib.mcap"
        code = main(["run", "play", "--transport", url, "--cycles", "2", "--out", str(log), "--json", "--quiet"])
        out, err = capsys.readouterr()
    assert code == 0, err
    result = json.loads(out)
    assert result["verdict"] == "ok" and result["cycles"] == 2 and result["transport"] == url
    assert result["ticks"] == 502 and result["link"]["lost"] == result["link"]["mux_slips"] == 0
    assert log.stat().st_size > 0


def test_play_passes_first_time_after_another_client_left_an_error_in_the_rig_queue(tmp_path, capsys):
    # Issue 22: this failed with "refused 'FORM:DATA ASC': Query UNTERMINATED (code -420)", exit 3.
    with gpib_rig_process("demo", "tcp:0", seed=3, addr=5) as url:
        with socket.create_connection(("127.0.0.1", int(url.split(":")[-1].split("?")[0]))) as other:
            other.sendall(b"++addr 5\n++read eoi\n++ver\n")  # a read with nothing to say queues -420
            answer = b""
            while not answer.endswith(b"\n"):  # the controller's version: the read before it has run
                answer += other.recv(4096)
            code = main(["run", "play", "--transport", url, "--cycles", "1", "--out", str(tmp_path / "stale.mcap"),
                         "--quiet"])
    assert code == 0, capsys.readouterr().err


def test_serve_refuses_a_bad_gpib_option(capsys):
    assert main(["rig", "serve", "--gpib", "udp:5"]) == 2
    assert "--gpib" in capsys.readouterr().err
