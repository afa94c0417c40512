"""Speed is measured here, never asserted: pytest-benchmark figures and the `bench perf` contract."""

from __future__ import annotations

import json

import numpy as np

from bench.cli import main
from bench.cli.perf import format_table
from bench.perf import log_samples_hz, run_all
from bench.session import open_rig
from logs.reader import RunReader


def test_bench_lockstep_exchange(benchmark):
    with open_rig("demo") as rig:
        scan = benchmark(rig.iface.exchange, [2100, 2000])
        assert scan.ref == rig.profile.ref_code


def test_bench_pipelined_stream_of_1000_ticks(benchmark):
    table = np.column_stack([2048 + np.arange(1000) % 50, np.full(1000, 2048)])
    with open_rig("demo") as rig:
        result = benchmark(rig.iface.stream, table, 8)
        assert not result.faults and len(result.scans) == 1000


def test_perf_json_contract(capsys):
    code = main(["perf", "--ticks", "200", "--realtime-seconds", "0.2", "--repeats", "1", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    figures = json.loads(out)
    for key in ("raw_roundtrip_hz", "lockstep_hz", "stream_hz", "lockstep_nolog_hz", "plant_steps_hz",
                "log_samples_hz"):
        assert figures[key] > 0
    assert set(figures["realtime"]) == {"500", "1000", "2000"}  # SPEC §11's rates by default
    assert len(figures["runs"]["raw_roundtrip_hz"]) == 1  # each repetition, beside the median
    for rate in figures["realtime"].values():
        assert {"p50_us", "p99_us", "max_us", "overrun_pct", "timer_p99_us", "timer_missed_pct"} <= set(rate)
        assert rate["p50_us"] <= rate["p99_us"] <= rate["max_us"]
        assert 0 <= rate["overrun_pct"] <= 100 and 0 <= rate["timer_missed_pct"] <= 100
        assert 0 <= rate["late_scans"] < rate["ticks"] and rate["node_slips"] >= 0  # embedded: the node's own count
    table = format_table(figures)
    for row in ("plant-only simulation", "MCAP logging", "500 Hz", "2000 Hz"):
        assert row in table


def test_a_realtime_rate_that_fails_costs_only_its_row(capsys):
    # The CLI refuses a rate the node's clock cannot take; the library, handed one, shows how a
    # rate that fails on the way (a lost node on a loaded machine) is reported.
    assert main(["perf", "--rates", "1000,20000"]) == 2
    assert "--rates" in capsys.readouterr().err
    figures = run_all(ticks=50, realtime_s=0.1, rates=(1000.0, 20000.0), repeats=1)
    assert figures["lockstep_hz"] > 0 and figures["realtime"]["1000"]["p99_us"] >= 0
    failed = figures["realtime"]["20000"]
    assert "sample interval" in failed["error"] and failed["timer_missed_pct"] >= 0
    assert "20000 Hz    failed: sample interval" in format_table(figures)


def test_logging_rate_counts_samples_in_a_finished_log(tmp_path):
    """The MCAP figure is samples that are really in the file, readable after close."""
    assert log_samples_hz(tmp_path, "robot", 300) > 0
    with RunReader(tmp_path / "logging.mcap") as log:
        samples = log.samples()
        assert len(samples["tick"]) == 300 and samples["adc"].shape == (300, 3)
        # The measurement logs one cycle's samples without a summary: the writer closes it.
        assert log.result == {"verdict": "ok", "cycles_logged": 1}
        assert [c["verdict"] for c in log.cycles()] == ["interrupted"]


def test_perf_over_gpib_reports_can_beside_it(capsys):
    code = main(["perf", "--transport", "gpib", "--ticks", "50", "--realtime-seconds", "0.1", "--repeats", "1",
                 "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    figures = json.loads(out)
    assert figures["transport"].startswith("gpib:socket://127.0.0.1:")
    assert figures["raw_roundtrip_hz"] > 0 and figures["can_raw_roundtrip_hz"] > 0
    assert set(figures["realtime"]) == {"100", "200"}
