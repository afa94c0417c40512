"""Node loss and restart (issue 12): SIGKILL the rig process mid-run, detect it, stop safely, resume.

The rig runs in its own process over interface-local UDP multicast (`bench.session.rig_process`);
the bench runs `bench run learn` in a thread of the test, through the real CLI path (so the
log is finished by `execute`, as for an operator). The detection latency is measured from the
kill to the moment the runner met the error (``stopped_at_monotonic_s``, CLOCK_MONOTONIC on
both sides) and asserted against the 0.5 s of SPEC §3.4 plus a stated allowance.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time

import pytest

from bench.cli import main
from bench.procedures.tablefile import parse_table
from bench.session import rig_process
from logs.reader import RunReader

pytestmark = pytest.mark.crossprocess

# SPEC §3.4: a dead node is detected within 0.5 s. The driver stops waiting when the bus has
# been silent for one poll with the heartbeat older than HEARTBEAT_DEAD_S (0.45 s), so the
# kill-to-error latency is at most 0.47 s plus the scheduler's delay in waking the bench.
DETECT_WITHIN_S = 0.5


def _learn(capsys, url: str, *extra: str) -> tuple[int, dict]:
    code = main(["run", "learn", "--transport", url, "--json", "--quiet", *extra])
    out = capsys.readouterr().out.strip().splitlines()
    return code, json.loads(out[-1])


def _wait_for(condition, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.01)


def test_a_killed_rig_is_detected_the_log_is_finished_and_learning_resumes_from_the_saved_table(
        udp_url, tmp_path, capsys, record_property):
    table, log = tmp_path / "tuned.csv", tmp_path / "lost.mcap"
    outcome: dict = {}

    with rig_process("demo", udp_url, seed=3) as proc:
        def run() -> None:
            outcome["code"], outcome["result"] = _learn(capsys, udp_url, "--learn-cycles", "40", "--bounds", "0",
                                                        "--save-table", str(table), "--out", str(log))

        bench = threading.Thread(target=run, name="bench-run")
        bench.start()
        # Kill once two tuned tables have been written: the run is mid-learning.
        _wait_for(table.exists, 30, "the first tuned table")
        first_saved = table.read_text()
        _wait_for(lambda: table.read_text() != first_saved, 30, "a second tuned table")
        killed_at = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        bench.join(timeout=20)
        assert not bench.is_alive(), "the bench did not stop after the rig was killed"

    code, result = outcome["code"], outcome["result"]
    latency = result["stopped_at_monotonic_s"] - killed_at
    record_property("node_loss_detection_ms", round(latency * 1e3, 1))
    print(f"node loss detected {latency * 1e3:.0f} ms after SIGKILL", file=sys.__stderr__)  # capsys holds stdout
    assert code == 1 and result["verdict"] == "fault" and result["stopped_by"] == "RigFault"
    assert 0 < latency <= DETECT_WITHIN_S
    assert result["bad_samples_logged"] is None  # a remote rig keeps its spoiled ticks to itself

    with RunReader(log) as reader:
        assert reader.finished and reader.result["verdict"] == "fault"
        cycles = reader.cycles()
        events = reader.messages("/bench/event")
    assert len(cycles) == result["cycles_attempted"] >= 2
    assert [e for e in events if e["kind"] == "fault"][-1]["message"].startswith("RigFault: node 1 lost")
    saved = parse_table(table.read_text())
    last_peak = max(result["peak_error_per_cycle"][-1])

    # Restart the rig; the learning run continues from the table saved before the kill.
    with rig_process("demo", udp_url, seed=4):
        code, resumed = _learn(capsys, udp_url, "--learn-cycles", "2", "--bounds", "0", "--initial-table", str(table),
                               "--out", str(tmp_path / "resumed.mcap"))
    assert code == 1 and resumed["verdict"] == "not-converged"  # bounds 0: it never calls itself tuned
    assert saved.shape == (251, 2)
    first_untuned = max(result["peak_error_per_cycle"][0])
    resumed_first = max(resumed["peak_error_per_cycle"][0])
    # It starts where the killed run stopped (one update further, noise aside), far from untuned.
    assert resumed_first <= last_peak + 5 and resumed_first < 0.8 * first_untuned
