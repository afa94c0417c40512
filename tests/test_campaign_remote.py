"""A rig in another process (issue 12): its fault record is the ground truth, and the wrong profile fails at once.

The rig runs as `bench rig serve` over an interface-local UDP multicast group. A bench run
there cannot know which scans the rig spoiled (``bad_samples_logged`` is None); the rig
process's ``--fault-record``, written when it stops, can tell, against the run's log read
back. A rig serving another profile than the one asked for is refused at once, naming both.
"""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from bench.cli import main
from bench.runner import bad_samples, logged_good_ticks
from bench.session import _wait_ready, open_rig, resolve_profile, rig_process
from drivers.errors import RigFault
from logs.reader import RunReader

pytestmark = pytest.mark.crossprocess


def test_the_rig_record_names_the_spoiled_ticks_and_none_is_in_the_log_as_good(udp_url, tmp_path):
    record_path, log = tmp_path / "record.json", tmp_path / "run.mcap"
    # A spike is the reading fault whose scans are logged (under the repeated cycle), so the
    # comparison has something to tell apart; 651 ticks a cycle, the spike in the second.
    with rig_process("robot", udp_url, seed=1, faults=["spike:tick=780"], fault_record=record_path):
        out = io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
            main(["run", "play", "--rig", "robot", "--transport", udp_url, "--cycles", "3", "--json", "--quiet",
                  "--out", str(log)])
        assert not record_path.exists()  # written at the stop, not before
    result = json.loads(out.getvalue())
    assert result["bad_samples_logged"] is None and "--fault-record" in result["bad_samples_basis"]
    record = json.loads(record_path.read_text())
    assert record["rig"] == "robot" and record["faults"] == ["spike:tick=780"]
    assert record["injected"]["spike"] == 1 == result["faults"]["spike"]["detected"]
    assert record["corrupted_ticks"]["spike"] == [780, 781, 782]  # the default spike lasts 3 ticks
    with RunReader(log) as reader:
        samples = reader.samples()
        verdicts = {c["cycle"]: c["verdict"] for c in reader.cycles()}
        flagged = np.array([m.get("bad", False) for m in reader.messages("/bench/sample")])  # a kept cycle's spike
    spoiled_logged = set(samples["tick"][np.isin(samples["tick"], [780, 781, 782])].tolist())
    assert spoiled_logged == {780, 781, 782}  # logged, as the record of the cycle ...
    good = logged_good_ticks(samples["cycle"], samples["tick"], verdicts, flagged)
    assert bad_samples(record["corrupted_ticks"], good) == 0
    everything = [[int(samples["tick"].min()), int(samples["tick"].max())]]
    assert bad_samples(record["corrupted_ticks"], everything) == 3  # ... and never as good data


def test_a_rig_serving_another_profile_is_refused_at_once_naming_both(udp_url):
    with rig_process("mill", udp_url) as proc:
        # Waiting for it would not change its answer: no retry until the 20 s timeout.
        with pytest.raises(RigFault, match=r"serves rig profile 'mill', not 'robot'"):
            _wait_ready(proc, resolve_profile("robot"), udp_url, 1, timeout_s=20.0)
        with pytest.raises(RigFault, match=r"serves rig profile 'mill', not 'robot'"):
            with open_rig("robot", udp_url):
                pass


def test_logged_good_ticks_skips_the_spoiled_cycles_and_merges_the_rest():
    cycles = np.array([0, 0, 1, 1, 2, 2, 3])
    ticks = np.array([1, 2, 3, 4, 5, 6, 7])
    verdicts = {0: "ok", 1: "repeat", 2: "saturated"}  # cycle 3 never finished
    assert logged_good_ticks(cycles, ticks, verdicts) == [[1, 2], [5, 6]]
    assert logged_good_ticks(cycles[:0], ticks[:0], {}) == []
