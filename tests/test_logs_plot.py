"""`bench logs plot|show|compare` on logs of real lockstep runs of every procedure (issue 25).

Each run happens once (module-scoped) and is short; what the figures draw is read back from
the matplotlib figure and compared with the log: values in the attached profile's units,
time in seconds, the error on its own axis, titles that name run, rig, cycle and verdict.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest

from bench.cli import main
from drivers.profile import RigProfile
from logs.inspect import axes
from logs.plot import draw
from logs.reader import RunReader

RUNS = {
    "play": ["play", "--rig", "demo", "--cycles", "2"],
    "learn": ["learn", "--rig", "robot", "--learn-cycles", "2", "--bounds", "0"],
    "speedup": ["speedup", "--rig", "robot", "--speedup-cycles", "4"],
    "identify": ["identify", "--rig", "mill"],
    "selftune": ["selftune", "--rig", "mill", "--duration", "3"],
    "mracs": ["mracs", "--rig", "robot"],
    "sweep": ["sweep", "--rig", "robot", "--freqs", "1,2"],
}
# What each --what is for; every one must work on every real log of those procedures.
KINDS = {
    "command,response,error": list(RUNS),
    "convergence": ["play", "learn", "speedup", "mracs"],
    "sp": ["speedup"],
    "model": ["identify", "selftune"],
}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("plots")
    out = {}
    for name, argv in RUNS.items():
        path = folder / f"{name}.mcap"
        assert main(["run", *argv, "--seed", "1", "--out", str(path), "--quiet"]) in (0, 1), name
        out[name] = path
    return out


def _profile(reader: RunReader) -> RigProfile:
    (ref,) = [a for a in reader.attachments if a.name.endswith(".profile.toml")]
    return RigProfile.from_mapping(tomllib.loads(reader.attachment(ref).data.decode()), ref.name)


def _png_has_content(path: Path) -> None:
    image = matplotlib.image.imread(path)
    ink = (image[..., :3] < 0.9).any(axis=-1)
    assert 0.01 < ink.mean() < 0.6
    assert len(np.unique(image[..., :3].reshape(-1, 3), axis=0)) > 20


@pytest.mark.parametrize(("what", "procedure"), [(w, p) for w, ps in KINDS.items() for p in ps])
def test_every_kind_works_on_every_real_log_it_is_for(logs, tmp_path, capsys, what, procedure) -> None:
    out = tmp_path / "figure.png"
    cycles = [["--cycle", "1" if procedure in ("play", "learn", "identify") else "0"], []] if "," in what else [[]]
    for extra in cycles:
        assert main(["logs", "plot", str(logs[procedure]), "--what", what, "--out", str(out), *extra]) == 0, \
            capsys.readouterr().err
        _png_has_content(out)


def test_series_are_in_profile_units_against_seconds_with_the_error_on_its_own_axis(logs) -> None:
    with RunReader(logs["learn"]) as reader:
        figure = draw(reader, "command,response,error", 1)
        samples = reader.samples(1)
        trace = [t for t in reader.messages("/bench/trace") if t["cycle"] == 1][-1]
        profile = _profile(reader)
        summary = [c for c in reader.cycles() if c["cycle"] == 1][0]
    grid = np.asarray(figure.axes).reshape(3, 2)
    for j, (dac, adc) in enumerate(profile.axes):
        signals, error = grid[j]
        command, response = signals.get_lines()[:2]
        np.testing.assert_allclose(command.get_xdata(), samples["t"])  # seconds, not ticks
        np.testing.assert_allclose(command.get_ydata(), dac.cal.to_value(samples["command"][:, j]))
        np.testing.assert_allclose(response.get_ydata(), adc.cal.to_value(samples["response"][:, j]))
        (line,) = [ln for ln in error.get_lines() if ln.get_label() == "error"]
        np.testing.assert_allclose(line.get_ydata(), np.asarray(trace["error"][j]) * dac.cal.slope)
        assert signals.get_ylabel() == f"{dac.name}, {dac.unit}" and error.get_ylabel() == f"{dac.name} error, {dac.unit}"
        # The error's own axis spans the error, not the position range.
        low, high = error.get_ylim()
        assert high - low < 0.5 * np.ptp(dac.cal.to_value(samples["command"][:, j]))
    assert grid[-1, 0].get_xlabel() == "t, s"
    title = figure._suptitle.get_text()
    assert "learn.mcap" in title and "robot" in title and "cycle 1" in title and summary["verdict"] in title


def test_selftune_draws_reference_response_and_r_minus_y_in_micrometres(logs) -> None:
    with RunReader(logs["selftune"]) as reader:
        figure = draw(reader, "command,response,error", 2)
        trace = [t for t in reader.messages("/bench/trace") if t["cycle"] == 2][-1]
    signals, error = figure.axes
    assert "um" in signals.get_ylabel() and "mill" in figure._suptitle.get_text()
    (reference,) = [ln for ln in signals.get_lines() if ln.get_label() == "reference"]
    np.testing.assert_allclose(reference.get_ydata(), trace["r"])
    (line,) = [ln for ln in error.get_lines() if ln.get_label() == "reference − response"]
    np.testing.assert_allclose(line.get_ydata(), np.subtract(trace["r"], trace["y"]))


def test_identify_has_no_error_to_draw_and_says_what_it_has(logs, tmp_path, capsys) -> None:
    out = tmp_path / "e.png"
    assert main(["logs", "plot", str(logs["identify"]), "--what", "error", "--cycle", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "expected series this log has: command, response" in err and not out.exists()
    with RunReader(logs["identify"]) as reader:
        figure = draw(reader, "command,response,error", 1)
    assert len(figure.axes) == 1  # no error panel for an open-loop test
    assert figure._suptitle.get_text().endswith("cycle 1 (ok): command, response")


def test_sp_plots_every_logged_sp_with_the_early_cycles_gaps(logs) -> None:
    with RunReader(logs["speedup"]) as reader:
        cycles = reader.cycles()
        figure = draw(reader, "sp")
        axis_list = axes(reader, 3)
    top, middle, ratios, shape = figure.axes
    np.testing.assert_allclose(top.get_lines()[0].get_ydata(), [c["duration_s"] for c in cycles])
    labels = [ln.get_label() for ln in ratios.get_lines()]
    assert {"SP5", "SP3 swing", "SP4 vertical"} <= set(labels)
    assert {"SP6 swing", "SP6 vertical", "SP6 horizontal"} <= {ln.get_label() for ln in shape.get_lines()}
    sp3 = ratios.get_lines()[labels.index("SP3 swing")].get_ydata()
    assert np.isnan(sp3[0]) and cycles[0]["sp3"] is None and np.isfinite(sp3[1:]).all()
    sp1 = middle.get_lines()[0]
    assert sp1.get_label() == f"SP1 {axis_list[0].name}, rad"
    np.testing.assert_allclose(sp1.get_ydata(), [abs(c["sp1"][0] * axis_list[0].command_cal.slope) for c in cycles])


def test_show_counts_every_procedures_samples(logs, capsys) -> None:
    for procedure, path in logs.items():
        with RunReader(path) as reader:
            first = reader.cycles()[0]
            logged = int(np.sum(reader.samples()["cycle"] == first["cycle"]))
        assert main(["logs", "show", str(path), "--cycle", str(first["cycle"]), "--json"]) == 0
        doc = json.loads(capsys.readouterr().out)
        assert doc["ticks_logged"] == logged == first["ticks"] > 0, procedure
        assert {"command", "response"} <= set(doc["series"]), procedure


def test_compare_shows_only_what_differs(logs, tmp_path, capsys) -> None:
    other = tmp_path / "learn-b.mcap"
    assert main(["run", *RUNS["learn"], "--gain", "0.5", "--seed", "1", "--out", str(other), "--quiet"]) in (0, 1)
    capsys.readouterr()  # the run's own result block
    assert main(["logs", "compare", str(logs["learn"]), str(other), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["run_differences"] == {"parameters.gain": {"a": [0.9], "b": [0.5]}}
    assert "cycles" not in doc["result_differences"] and "final_peak_error" in doc["result_differences"]
    assert main(["logs", "compare", str(logs["learn"]), str(other)]) == 0
    text = capsys.readouterr().out
    assert "run.parameters.gain: A [0.9] | B [0.5]" in text and "run.parameters.motion" not in text
    assert "run.versions" not in text


def test_a_time_window_draws_only_those_seconds(logs, tmp_path, capsys) -> None:
    with RunReader(logs["identify"]) as reader:
        figure = draw(reader, "command,response", 1, (16.0, 17.0))
        t = reader.samples(1)["t"]
    (panel,) = figure.axes
    x = panel.get_lines()[0].get_xdata()
    np.testing.assert_array_equal(x, t[(t >= 16.0) & (t <= 17.0)])
    assert figure._suptitle.get_text().endswith("t 16..17 s")
    for window, message in (("1:2", "a window that holds samples"), ("2:1", "finite T0 < T1"), ("a:b", "T0:T1")):
        assert main(["logs", "plot", str(logs["identify"]), "--cycle", "1", "--time", window,
                     "--out", str(tmp_path / "w.png")]) == 2
        assert message in capsys.readouterr().err
