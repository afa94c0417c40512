"""``bench logs recover``: a killed run keeps every completed cycle."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_logs_writer import START_NS, write_run

from bench.cli import build_parser, main
from drivers.errors import BadValue
from logs.reader import RunReader
from logs.recover import recover
from logs.verify import verify
from logs.writer import RunLog


def _bench_run_exists() -> bool:
    try:
        build_parser().parse_args(["run", "play", "--help"])
    except SystemExit as exc:
        return exc.code == 0
    return True


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("recover") / "run.mcap"
    return path, write_run(path, cycles=5, ticks=40)


def _cut_inside_chunk(path: Path, target: Path, chunk: int) -> Path:
    with RunReader(path) as reader:
        ref = reader.chunks[chunk]
    target.write_bytes(path.read_bytes()[: ref.offset + ref.length // 2])
    return target


def test_recover_keeps_every_completed_cycle_and_nothing_of_the_cut_one(
    finished: tuple[Path, dict], tmp_path: Path
) -> None:
    path, logged = finished
    cut = _cut_inside_chunk(path, tmp_path / "cut.mcap", chunk=3)  # cycle 3's chunk, cut in half
    report = recover(cut, tmp_path / "fixed.mcap")
    assert report["cycles"] == 3 and not report["was_finished"]
    assert "ends inside a chunk record" in report["reason"]
    assert verify(str(tmp_path / "fixed.mcap"))["ok"]
    with RunReader(tmp_path / "fixed.mcap") as fixed:
        assert fixed.finished
        assert fixed.cycles() == logged["/bench/cycle"][:3]
        assert fixed.messages("/bench/sample") == logged["/bench/sample"][: 3 * 40]
        assert fixed.result == {
            "verdict": "unfinished", "recovered": True, "recovered_from": str(cut), "cycles": 3,
            "cycles_attempted": 3, "ticks": 120, "reason": report["reason"],
        }
        assert fixed.run == RunReader(path).run
        assert [a.name for a in fixed.attachments] == ["motion.toml"]


def test_recover_drops_whole_chunks_of_a_cycle_that_never_finished(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    log = RunLog(path, {"procedure": "play"}, start_ns=START_NS)
    tick = 0
    for cycle in range(3):
        for _ in range(25):
            tick += 1
            log.sample({"cycle": cycle, "tick": tick, "t": tick * 0.01, "command": [5], "response": [4]})
        if cycle < 2:
            log.cycle({"cycle": cycle, "t": tick * 0.01, "ticks": 25, "first_tick": tick - 25, "verdict": "ok"})
    log.flush()  # cycle 2's samples are in whole chunks, but its summary never comes
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(path.read_bytes())  # the file as a SIGKILL now would leave it
    log.close()
    report = recover(killed, tmp_path / "fixed.mcap")
    assert (report["cycles"], report["messages_kept"], report["messages_dropped"]) == (2, 52, 25)
    assert verify(str(tmp_path / "fixed.mcap"))["ok"]


def test_recovering_a_finished_log_rewrites_it_whole(finished: tuple[Path, dict], tmp_path: Path) -> None:
    path, logged = finished
    report = recover(path, tmp_path / "copy.mcap")
    assert report["was_finished"] and report["messages_dropped"] == 0 and report["reason"] is None
    with RunReader(path) as a, RunReader(tmp_path / "copy.mcap") as b:
        for topic in a.topics:
            assert b.messages(topic) == a.messages(topic)
        assert b.result == a.result == {"verdict": "ok", "cycles": 5, "ticks": 200}


def test_recover_refuses_to_overwrite_its_input(finished: tuple[Path, dict]) -> None:
    path, _ = finished
    with pytest.raises(BadValue, match="a different file from IN"):
        recover(path, path)


@pytest.mark.skipif(not _bench_run_exists(), reason="`bench run play` (the runner, issue 2) is not built yet")
def test_a_run_killed_with_sigkill_keeps_every_completed_cycle(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    log = tmp_path / "killed.mcap"
    command = [sys.executable, "-m", "bench", "run", "play", "--rig", "demo", "--cycles", "200",
               "--out", str(log), "--seed", "7", "--json", "--quiet"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        # Poll the file itself until it holds two completed cycles; the deadline only guards a hang.
        deadline = time.monotonic() + 120
        completed = 0
        while completed < 2:
            assert proc.poll() is None, f"bench run ended early: {proc.communicate()}"
            assert time.monotonic() < deadline, "no two completed cycles in the log within 120 s"
            try:
                with RunReader(log) as reader:
                    completed = len(reader.cycles())
            except BadValue:
                pass  # not created yet, or not even its magic written yet
            if completed < 2:
                try:
                    proc.wait(timeout=0.05)
                except subprocess.TimeoutExpired:
                    pass
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL

    report = verify(str(log))
    assert not report["ok"] and not report["finished"]
    assert report["problems"][0]["check"] == "finished" and "unfinished" in report["problems"][0]["problem"]
    with RunReader(log) as reader:
        before = reader.cycles()
        samples_before = len(reader.messages("/bench/sample"))
    assert len(before) >= 2

    # Exit 1: the killed run's result record (and any of the cycle in progress) is lost.
    assert main(["logs", "recover", str(log), str(tmp_path / "recovered.mcap"), "--json"]) == 1
    recovered = json.loads(capsys.readouterr().out)
    assert recovered["cycles"] == len(before) and recovered["lost"] and recovered["result_lost"]
    assert recovered["reason"] and not recovered["lost_cycles"]
    assert main(["logs", "cycles", str(tmp_path / "recovered.mcap"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows == before  # every completed cycle, unchanged
    assert [row["cycle"] for row in rows] == list(range(len(before)))
    fixed = verify(str(tmp_path / "recovered.mcap"))
    assert fixed["ok"], fixed["problems"]
    with RunReader(tmp_path / "recovered.mcap") as reader:
        assert reader.counts()["/bench/sample"] == sum(row["ticks"] for row in rows) <= samples_before
