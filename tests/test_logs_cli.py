"""``bench logs …`` from the command line: output, files written, exit codes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest
from test_logs_writer import write_run

from bench.cli import main


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("cli") / "run.mcap"
    return path, write_run(path, cycles=3, ticks=40, axes=2)


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> Any:
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_info_reports_metadata_topics_counts_duration_and_result(run, capsys) -> None:
    path, logged = run
    doc = _json(capsys, "logs", "info", str(path))
    assert doc["finished"] and doc["run"]["procedure"] == "learn" and doc["result"]["verdict"] == "ok"
    assert {topic: entry["count"] for topic, entry in doc["topics"].items()} == {
        topic: len(messages) for topic, messages in logged.items()
    }
    assert doc["topics"]["/bench/sample"]["schema"] == "hil_bench.Sample"
    assert doc["duration_s"] == pytest.approx(logged["/bench/sample"][-1]["t"])
    assert doc["attachments"] == [{"name": "motion.toml", "media_type": "application/toml", "size_bytes": 25}]
    assert main(["logs", "info", str(path)]) == 0
    text = capsys.readouterr().out
    assert "finished" in text and "/bench/sample" in text and "run.procedure: learn" in text


def test_cycles_lists_every_cycle_summary(run, capsys) -> None:
    path, logged = run
    assert _json(capsys, "logs", "cycles", str(path)) == logged["/bench/cycle"]
    assert main(["logs", "cycles", str(path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 + 3 and lines[1].split()[:3] == ["0", "40", "ok"]


def test_show_gives_a_cycles_summary_statistics_and_events(run, capsys) -> None:
    path, logged = run
    doc = _json(capsys, "logs", "show", str(path), "--cycle", "1")
    assert doc["summary"] == logged["/bench/cycle"][1]
    error = np.asarray(logged["/bench/trace"][1]["error"], dtype=float)
    np.testing.assert_allclose(doc["series"]["error"]["peak_abs"], np.abs(error).max(axis=1))
    np.testing.assert_allclose(doc["series"]["error"]["rms"], np.sqrt((error**2).mean(axis=1)))
    assert doc["ticks_logged"] == 40
    assert [e["message"] for e in doc["events"]] == ["half way"]


def test_export_csv_reads_back_with_numpy_equal_to_what_was_logged(run, tmp_path, capsys) -> None:
    path, logged = run
    files = _json(capsys, "logs", "export", str(path), "--format", "csv", "--out", str(tmp_path))["files"]
    assert sorted(Path(f).name for f in files) == ["cycles.csv", "samples.csv", "traces.csv"]
    samples = np.genfromtxt(tmp_path / "samples.csv", delimiter=",", names=True, deletechars="")
    expected = logged["/bench/sample"]
    np.testing.assert_array_equal(samples["tick"], [s["tick"] for s in expected])
    np.testing.assert_array_equal(samples["t"], [s["t"] for s in expected])  # exact: floats written round-trip
    for axis in range(2):
        np.testing.assert_array_equal(samples[f"response[{axis}]"], [s["response"][axis] for s in expected])
        np.testing.assert_array_equal(samples[f"command[{axis}]"], [s["command"][axis] for s in expected])
    cycles = np.genfromtxt(tmp_path / "cycles.csv", delimiter=",", names=True, deletechars="", dtype=None,
                           encoding="utf-8")
    np.testing.assert_array_equal(cycles["peak_error[1]"], [c["peak_error"][1] for c in logged["/bench/cycle"]])
    np.testing.assert_array_equal(cycles["mean_error[0]"], [c["mean_error"][0] for c in logged["/bench/cycle"]])
    assert list(cycles["verdict"]) == ["ok"] * 3 and list(cycles["faults.lost"]) == [0] * 3
    traces = np.genfromtxt(tmp_path / "traces.csv", delimiter=",", names=True, deletechars="")
    cycle_2 = traces[traces["cycle"] == 2]
    np.testing.assert_array_equal(cycle_2["error[1]"], logged["/bench/trace"][2]["error"][1])


def test_export_npz_holds_the_same_arrays(run, tmp_path, capsys) -> None:
    path, logged = run
    (file,) = _json(capsys, "logs", "export", str(path), "--format", "npz", "--out", str(tmp_path))["files"]
    with np.load(file) as data:
        np.testing.assert_array_equal(data["samples_response"], [s["response"] for s in logged["/bench/sample"]])
        np.testing.assert_array_equal(data["cycles_peak_error"], [c["peak_error"] for c in logged["/bench/cycle"]])
        np.testing.assert_array_equal(data["trace_0_command"], logged["/bench/trace"][0]["command"])
        assert list(data["cycles_verdict"]) == ["ok"] * 3


@pytest.mark.parametrize(
    "argv",
    [["--cycle", "1"], [], ["--what", "convergence"], ["--what", "sp"], ["--what", "model"], ["--what", "error", "--cycle", "0"]],
)
def test_plot_writes_a_png_with_content(run, tmp_path, capsys, argv) -> None:
    path, _ = run
    out = tmp_path / "figure.png"
    assert _json(capsys, "logs", "plot", str(path), "--out", str(out), *argv) == {"png": str(out)}
    image = matplotlib.image.imread(out)
    assert image.shape[0] >= 300 and image.shape[1] >= 800
    ink = (image[..., :3] < 0.9).any(axis=-1)  # anything not (near) white
    assert 0.01 < ink.mean() < 0.6
    assert len(np.unique(image[..., :3].reshape(-1, 3), axis=0)) > 20  # lines, text, colours: not blank


def test_compare_puts_two_runs_side_by_side(run, tmp_path, capsys) -> None:
    path, logged = run
    other = tmp_path / "other.mcap"
    other_logged = write_run(other, cycles=2, ticks=40, axes=2, seed=3)
    doc = _json(capsys, "logs", "compare", str(path), str(other))
    assert doc["run_differences"] == {"seed": {"a": 0, "b": 3}}
    assert [row["cycle"] for row in doc["cycles"]] == [0, 1, 2] and doc["cycles"][2]["b"] is None
    expected = np.subtract(other_logged["/bench/cycle"][1]["peak_error"], logged["/bench/cycle"][1]["peak_error"])
    np.testing.assert_allclose(doc["cycles"][1]["change"]["peak_error"], expected)
    assert (doc["overall"]["a"]["cycles"], doc["overall"]["b"]["cycles"]) == (3, 2)
    assert doc["overall"]["a"]["best_cycle"] == 2  # the error halves every cycle
    assert main(["logs", "compare", str(path), str(other)]) == 0
    assert "run.seed: A 0 | B 3" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["info", "{missing}"], "log file: got '{missing}', expected a readable MCAP file"),
        (["cycles", "{empty}"], "expected an MCAP file (this one is empty)"),
        (["info", "{text}"], "it does not start with the MCAP magic"),
        (["show", "{run}", "--cycle", "7"], "--cycle: got 7, expected a logged cycle: 0..2"),
        (["plot", "{run}", "--cycle", "9", "--out", "{png}"], "--cycle: got 9"),
        (["plot", "{run}", "--what", "speed", "--out", "{png}"], "--what: got 'speed'"),
        (["export", "{text}", "--out", "{dir}"], "MCAP magic"),
    ],
)
def test_bad_input_is_a_clear_error_and_exit_2(run, tmp_path, capsys, argv, message) -> None:
    path, _ = run
    (tmp_path / "empty.mcap").write_bytes(b"")
    (tmp_path / "text.mcap").write_text("cycle,tick\n0,1\n")
    names = {"missing": str(tmp_path / "nope.mcap"), "empty": str(tmp_path / "empty.mcap"),
             "text": str(tmp_path / "text.mcap"), "run": str(path), "png": str(tmp_path / "x.png"),
             "dir": str(tmp_path / "out")}
    assert main(["logs", *[a.format(**names) for a in argv]]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench: error: ") and message.format(**names) in err


def test_the_console_script_runs_logs_commands(run) -> None:
    path, _ = run
    done = subprocess.run([sys.executable, "-m", "bench", "logs", "cycles", str(path), "--json"],
                          capture_output=True, text=True, check=False, timeout=120)
    assert done.returncode == 0, done.stderr
    assert [row["cycle"] for row in json.loads(done.stdout)] == [0, 1, 2]
