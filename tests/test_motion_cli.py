"""`bench motion show|check|plot|study|list` through the real argument parser."""

from __future__ import annotations

import json

import pytest

from bench.cli import main

LIMITED_DEMO = """
[rig]
name = "slow-demo"
plant = "demo"
sample_interval_s = 0.01
[adc]
ref_code = 3900
ref_tolerance = 40
[[dac]]
name = "u0"
unit = "V"
cal = [[0, -10.0], [4095, 10.0]]
safe_code = 2048
feedback = "y0"
max_velocity = 5.0
[[dac]]
name = "u1"
unit = "V"
cal = [[0, -10.0], [4095, 10.0]]
safe_code = 2048
feedback = "y1"
[[adc.channel]]
mux = 0
name = "y0"
cal = [[0, -10.0], [4095, 10.0]]
[[adc.channel]]
mux = 1
name = "y1"
cal = [[0, -10.0], [4095, 10.0]]
"""


def test_show_prints_segments_and_peaks(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["motion", "show", "vernon-6.14", "--param", "rise=1.26", "--interval", "0.01"]) == 0
    out = capsys.readouterr().out
    assert "rise=1.26" in out and "5.02 s = 503 samples at 10 ms" in out
    rise = next(line for line in out.splitlines() if line.strip().startswith("rise"))
    assert "quintic" in rise and "1.260" in rise and "100..226" in rise and "yes" in rise


def test_show_json_is_machine_readable(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["motion", "show", "demo", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["axes"] == ["u0", "u1"] and data["samples"] == 251
    assert [r["segment"] for r in data["segments"] if r["tuned"]] == ["rise", "rise"]


def test_check_passes_a_feasible_motion_and_fails_one_that_is_not(tmp_path, capsys) -> None:
    assert main(["motion", "check", "demo"]) == 0
    assert "verdict: feasible" in capsys.readouterr().out
    rig = tmp_path / "slow-demo.toml"
    rig.write_text(LIMITED_DEMO)
    assert main(["motion", "check", "demo", "--rig", str(rig)]) == 1
    out = capsys.readouterr().out
    assert "segment 'rise' axis u0 velocity" in out and "max_velocity 5 V/s" in out and "NOT feasible" in out
    assert main(["motion", "check", "demo", "--rig", str(rig), "--param", "rise=3"]) == 0


def test_bad_input_is_exit_2_with_a_message(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["motion", "show", "demo", "--param", "rsie=1"]) == 2
    assert "motion parameter: got 'rsie'" in capsys.readouterr().err
    assert main(["motion", "show", "no-such-motion"]) == 2
    assert main(["motion", "show", "demo", "--param", "rise"]) == 2


def test_plot_writes_a_png_only_where_told(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["motion", "show", "demo"]) == 0
    assert main(["motion", "check", "demo"]) == 0
    assert list(tmp_path.iterdir()) == []
    out = tmp_path / "plots" / "demo.png"
    out.parent.mkdir()
    assert main(["motion", "plot", "demo", "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["motion", "show", "vernon-6.14", "--out", str(tmp_path / "show.png")]) == 0
    assert sorted(p.name for p in tmp_path.rglob("*.png")) == ["demo.png", "show.png"]


def test_study_reports_a_table_and_its_run_time(tmp_path, capsys) -> None:
    png = tmp_path / "study.png"
    assert main(["motion", "study", "--period-max", "3", "--period-step", "1", "--sampling", "16,inf",
                 "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert "quintic" in out and "  3.00" in out and "ms" in out.splitlines()[-1]
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_list_names_the_shipped_motions(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["motion", "list"]) == 0
    out = capsys.readouterr().out
    for name in ("vernon-6.14", "vernon-6.26", "vernon-7.22", "vernon-5.14", "vernon-8.11", "mill-square", "demo"):
        assert name in out


def test_list_json_gives_each_shipped_motion_its_units_and_duration(capsys: pytest.CaptureFixture[str]) -> None:
    from bench.motion import load_motion, shipped_motions

    assert main(["motion", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [row["name"] for row in rows] == list(shipped_motions())
    for row in rows:
        motion = load_motion(row["name"])
        assert (row["units"], row["duration_s"], row["description"]) == (motion.units, motion.duration_s,
                                                                          motion.description)
