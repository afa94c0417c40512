"""`bench campaign`: a parameter study on a local Dask cluster of worker processes.

Not the fault campaigns of test_campaign_faults.py & co.: these are grid × seed studies
(bench/campaign). Every row is checked against the same run done by `bench run` in this
process; a finished campaign run again runs nothing; bad campaign files stop before any run.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from bench.campaign import spec
from bench.campaign.engine import RECORDS, load_records
from bench.cli import main
from logs.verify import verify

# A tiny learning study on the demo rig: 2 × 2 grid points × 2 seeds = 8 runs of a few cycles.
# learn-cycles 1 and 2 stop as not-converged and a MUX slipping at 2 % of ticks faults the
# run (both exit 1): a failing run is a row, not a crash of the campaign.
CAMPAIGN = """
[campaign]
name = "tiny-learn"
seeds = [0, 3]

[run]
procedure = "learn"
rig = "demo"
[run.options]
bounds = "3,3"

[grid]
learn-cycles = [1, 2]
fault = ["", "mux-slip:rate=0.02"]

[summary]
figure = ["final_peak_error.0", "updates"]
rows = "learn-cycles"
columns = "fault"
"""

# `link.frames_rx` counts the node's heartbeats too, sent at 10 Hz on the wall clock (not the
# lockstep clock), so it is the one figure of a run that depends on how long the run took.
_WALL_CLOCK_FIGURES = {"frames_rx"}


def _comparable(report: dict) -> dict:
    out = {k: v for k, v in report.items() if k != "log"}
    out["link"] = {k: v for k, v in out["link"].items() if k not in _WALL_CLOCK_FIGURES}
    return out


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The tiny campaign, run once on a local cluster of 2 worker processes."""
    root = tmp_path_factory.mktemp("campaign")
    toml = root / "tiny.toml"
    toml.write_text(CAMPAIGN)
    folder = root / "out"
    code = main(["campaign", str(toml), "--out", str(folder), "--workers", "2"])
    return toml, folder, code


def test_every_row_is_what_bench_run_prints(finished, tmp_path, capsys):
    toml, folder, code = finished
    campaign = spec.load(toml)
    records = load_records(folder)
    assert code == 1  # it ran; the short learning runs did not converge
    assert len(campaign.runs) == 8 and set(records) == {run.run_id for run in campaign.runs}
    assert {r["worker"] for r in records.values()} and len({r["worker"] for r in records.values()}) == 2
    capsys.readouterr()
    for run in campaign.runs:
        record = records[run.run_id]
        exit_code = main([*run.argv, "--out", str(tmp_path / "seq.mcap"), "--json", "--quiet"])
        printed = json.loads(capsys.readouterr().out)
        assert record["exit_code"] == exit_code
        assert _comparable(record["report"]) == _comparable(printed), run.run_id
        assert verify(str(folder / record["log"]))["ok"]
    with open(folder / "results.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    assert [(row["learn-cycles"], row["fault"], row["seed"]) for row in table] == [
        (str(run.point["learn-cycles"]), run.point["fault"], str(run.seed)) for run in campaign.runs]
    for row in table:  # the slipping MUX faults the run (a row with its reason), the rest ran out of cycles
        assert row["verdict"] == ("fault" if row["fault"] else "not-converged")
        assert bool(row["reason"]) == bool(row["fault"])
    assert all(row["exit_code"] == "1" for row in table)
    assert all(float(row["final_peak_error.0"]) > 0 for row in table if not row["fault"])
    assert (folder / "summary.png").stat().st_size > 0
    assert "final_peak_error.0: mean over seeds [0, 3]" in (folder / "summary.txt").read_text()


def test_a_finished_campaign_runs_nothing_again(finished, capsys):
    toml, folder, _ = finished
    before = (folder / RECORDS).read_bytes()
    logs = {p: p.stat().st_mtime_ns for p in (folder / "logs").iterdir()}
    capsys.readouterr()
    code = main(["campaign", str(toml), "--out", str(folder), "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 1 and summary["ran"] == 0 and summary["skipped"] == 8 and summary["workers"] == 0
    assert (folder / RECORDS).read_bytes() == before
    assert {p: p.stat().st_mtime_ns for p in (folder / "logs").iterdir()} == logs


def test_a_run_whose_log_is_gone_or_damaged_or_redone_runs_again(finished, tmp_path, capsys):
    toml, folder, _ = finished
    copy = tmp_path / "out"
    copy.mkdir()
    (copy / RECORDS).write_bytes((folder / RECORDS).read_bytes())
    (copy / "logs").mkdir()
    logs = sorted((folder / "logs").iterdir())
    for log in logs[2:]:
        (copy / "logs" / log.name).write_bytes(log.read_bytes())
    damaged = copy / "logs" / logs[2].name
    damaged.write_bytes(damaged.read_bytes()[:-100])  # a torn file: its footer is gone
    records = load_records(folder)
    again = {p.name for p in logs[:3]} | {Path(r["log"]).name for r in records.values() if r["verdict"] == "fault"}
    capsys.readouterr()
    code = main(["campaign", str(toml), "--out", str(copy), "--workers", "1", "--redo", "fault", "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert 3 < len(again) < 8
    assert code == 1 and summary["ran"] == len(again) and summary["skipped"] == 8 - len(again)
    assert all(verify(str(p))["ok"] for p in (copy / "logs").iterdir())
    assert not list((copy / "logs").glob("*.partial"))


@pytest.mark.parametrize("mutation, named", [
    (lambda t: t + "\n[extra]\nx = 1\n", "unknown key 'extra'"),
    (lambda t: t.replace('procedure = "learn"', 'procedure = "lern"'), "invalid choice: 'lern'"),
    (lambda t: t.replace("learn-cycles = [1, 2]", "learn-cyclez = [1, 2]"), "unrecognized arguments: --learn-cyclez"),
    (lambda t: t.replace("learn-cycles = [1, 2]", "learn-cyc = [1, 2]"), "learn-cyc"),  # argparse would take it
    (lambda t: t.replace("learn-cycles = [1, 2]", "learn-cycles = [1, 0]"), "expected at least 1"),
    (lambda t: t.replace('bounds = "3,3"', "seed = 4"), "give seeds in [campaign] seeds"),
    (lambda t: t.replace("seeds = [0, 3]", "seeds = [0, -1]"), "seeds"),
    (lambda t: t.replace('rows = "learn-cycles"', 'rows = "gain"'), "rows"),
    (lambda t: t.replace('"mux-slip:rate=0.02"', '"mux-slip:rate=0.02", {rate = 1}'), "a number, a string or true"),
    (lambda t: t.replace("[grid]", "[grid\n"), "invalid TOML"),
])
def test_bad_campaign_file_is_one_line_exit_2_before_anything(tmp_path, capsys, mutation, named):
    toml = tmp_path / "bad.toml"
    toml.write_text(mutation(CAMPAIGN))
    folder = tmp_path / "out"
    code = main(["campaign", str(toml), "--out", str(folder)])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("bench: error:") and named in err, err
    assert not folder.exists()


def test_shipped_campaigns_validate():
    shipped = sorted((Path(spec.__file__).parent.parent / "campaigns").glob("*.toml"))
    assert len(shipped) >= 4
    for path in shipped:
        campaign = spec.load(path)
        assert campaign.runs and campaign.summary.figures
