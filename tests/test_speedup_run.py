"""`bench run speedup` end to end: the table 8.11 speed-up on the robot rig, logged and saved."""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.cli import main
from bench.procedures.tablefile import parse_table
from logs.reader import RunReader


@pytest.mark.parametrize("payload", ["0", "16.2"])
def test_speedup_from_3_s_lands_in_vernons_band_then_learn_cuts_the_errors(tmp_path, capsys, payload):
    """Vernon ch. 8: from 3 s with R = 0.95 the chosen duration is 1.21 s; SPEC band 1.0–1.3 s."""
    log, table = tmp_path / "speedup.mcap", tmp_path / "fast.csv"
    code = main(["run", "speedup", "--rig", "robot", "--motion", "vernon-8.11", "--R", "0.95", "--learn",
                 "--learn-cycles", "6", "--plant-param", f"payload_kg={payload}",
                 "--out", str(log), "--save-table", str(table), "--json"])
    out, err = capsys.readouterr()
    result = json.loads(out)
    assert code == (0 if result["verdict"] == "tuned" else 1), err
    # the learning phase tuned, ran to its cap, or stopped improving above a bound
    assert result["verdict"] in ("tuned", "not-converged", "converged-above-bounds")

    durations, sp6 = result["durations"], np.array(result["sp6"])
    assert durations[0] == 3.0 and all(b < a for a, b in zip(durations, durations[1:]))
    assert 1.0 <= result["chosen_duration"] <= 1.3 and result["chosen_duration"] == durations[-2]
    assert np.all(sp6[:-1] >= 0.95) and sp6[-1].min() < 0.95  # the cut-off ended the search
    assert np.all(np.abs(sp6[0] - 1) < 0.2)  # near 1 at the slow start

    with RunReader(log) as reader:
        cycles = reader.cycles()
    search = [c for c in cycles if c.get("phase") == "speedup"]
    learning = [c for c in cycles if c.get("phase") == "learn"]
    assert [c["duration_s"] for c in search] == durations
    assert all({f"sp{i}" for i in range(1, 7)} <= set(c) for c in search)
    assert search[-1]["verdict"] == "saturated"
    assert len(learning) == 7 and {c["duration_s"] for c in learning} == {result["chosen_duration"]}
    first, last = np.array(learning[0]["peak_error"]), np.array(result["final_peak_error"])
    assert np.all(last < first / 2)
    assert "duration_s 3.0" in err and "sp6 [" in err  # progress lines carry duration and SP6

    saved = parse_table(table.read_text())
    rise_samples = round(result["chosen_duration"] / 0.01)
    assert len(saved) == 851 - 300 + rise_samples  # the 3 s table with its rise re-timed
