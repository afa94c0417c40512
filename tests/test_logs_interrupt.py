"""A run stopped by Ctrl-C, or a process that dies with its log open, leaves a log `verify` accepts.

Real processes: `bench run play` sent SIGINT while a cycle is on its way into the file, and a
Python process that raises with a run log open mid-cycle (the shape of a crash in a save
path). Waits poll the log file itself; each is bounded only to catch a hang.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from drivers.errors import BadValue
from logs.reader import RunReader
from logs.verify import verify

_DEADLINE_S = 180


def _samples_beyond_summaries(log: Path) -> bool:
    """True once the file holds samples of a cycle whose summary is not in it yet."""
    try:
        with RunReader(log) as reader:
            summarised = sum(c.get("ticks", 0) for c in reader.cycles())
            return reader.counts().get("/bench/sample", 0) > summarised
    except BadValue:
        return False  # not created yet, or not even its magic written yet


def test_ctrl_c_mid_cycle_leaves_a_log_that_verifies(tmp_path: Path) -> None:
    log = tmp_path / "interrupted.mcap"
    # A 100 s rise: about 10,000 samples a cycle, so a cycle reaches the file in several chunks.
    command = [sys.executable, "-m", "bench", "run", "play", "--rig", "demo", "--param", "rise=100",
               "--cycles", "3", "--seed", "3", "--out", str(log), "--quiet"]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + _DEADLINE_S
        while not _samples_beyond_summaries(log):
            assert proc.poll() is None, f"bench run ended before a cycle was under way: {proc.communicate()}"
            assert time.monotonic() < deadline, "no cycle under way in the log"
            try:
                proc.wait(timeout=0.02)
            except subprocess.TimeoutExpired:
                pass
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=_DEADLINE_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        stderr = proc.stderr.read().decode()
        proc.stderr.close()
    assert proc.returncode == 130, stderr
    report = verify(str(log))
    assert report["ok"], report["problems"]
    with RunReader(log) as reader:
        assert reader.finished and reader.result["verdict"] == "interrupted"
        summaries = reader.cycles()
        logged = set(reader.samples()["cycle"].tolist())
        # Every cycle with samples has its summary: a cut one says it was interrupted.
        assert logged <= {c["cycle"] for c in summaries}
        assert all(c["verdict"] in ("ok", "interrupted") for c in summaries)
        assert reader.result["cycles_logged"] == len(summaries) >= 1


def test_a_process_that_dies_with_its_log_open_mid_cycle_leaves_a_log_that_verifies(tmp_path: Path) -> None:
    log = tmp_path / "crashed.mcap"
    script = textwrap.dedent(f"""
        from logs.writer import RunLog
        log = RunLog({str(log)!r}, {{"procedure": "play"}})
        for tick in range(1, 41):
            log.sample({{"cycle": 0, "tick": tick, "t": tick * 0.01, "command": [5], "response": [4]}})
        log.cycle({{"cycle": 0, "t": 0.4, "ticks": 40, "first_tick": 0, "verdict": "ok"}})
        for tick in range(41, 61):  # cycle 1 is under way when the save fails
            log.sample({{"cycle": 1, "tick": tick, "t": tick * 0.01, "command": [5], "response": [4]}})
        open({str(tmp_path)!r}, "w")  # IsADirectoryError, uncaught
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=_DEADLINE_S,
                          cwd=Path(__file__).resolve().parents[1], check=False)
    assert done.returncode == 1 and "IsADirectoryError" in done.stderr
    report = verify(str(log))
    assert report["ok"], report["problems"]
    with RunReader(log) as reader:
        assert reader.finished
        assert reader.result == {"verdict": "unfinished", "reason": "the process exited with its run log still open",
                                 "cycles_logged": 2}
        first, cut = reader.cycles()
        assert first["verdict"] == "ok"
        assert (cut["cycle"], cut["verdict"], cut["first_tick"], cut["ticks"]) == (1, "interrupted", 40, 20)
