"""The results panel's figures, read from real runs' results and cycle summaries (demo rig, lockstep)."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from bench.cli import main
from tui.results import figures_of

_RUNS = {
    "identify": [],
    "selftune": [],
    "sweep": ["--axis", "u0", "--points", "3"],
    "mracs": ["--cycles", "1"],
    "speedup": ["--speedup-cycles", "2"],
    "learn": ["--learn-cycles", "2"],
    "play": ["--cycles", "2"],
}


def run(name: str, tmp_path, capsys) -> tuple[dict, list[dict]]:
    log = tmp_path / f"{name}.mcap"
    main(["run", name, "--rig", "demo", "--quiet", "--json", "--out", str(log), *_RUNS[name]])
    result = json.loads(capsys.readouterr().out)
    with open(log, "rb") as f:
        cycles = [json.loads(m.data) for _, c, m in make_reader(f).iter_messages() if c.topic == "/bench/cycle"]
    return result, cycles


@pytest.mark.parametrize(("name", "lines", "plots"), [
    ("identify", ["order (na, nb, nk)", "validation fit", "DC gain"], ["Bode magnitude", "Bode phase"]),
    ("selftune", ["overshoot, measured / design", "closed-loop poles, measured", "closed-loop poles, design"],
     ["tracking_rms"]),
    ("sweep", ["u0: 3 frequencies"], ["frequency response: gain", "frequency response: phase"]),
    ("mracs", ["u0: peak error tuned"], ["peak error per cycle: tuned", "peak error per cycle: untuned"]),
    ("speedup", ["cycle 0:"], ["duration per cycle", "SP6 per cycle"]),
    ("learn", ["final peak error, tuned window", "final peak error, whole cycle"],
     ["peak error per cycle against the bounds, codes"]),
    ("play", [], ["peak error per cycle"]),
])
def test_each_procedure_shows_its_final_figures(name, lines, plots, tmp_path, capsys):
    result, cycles = run(name, tmp_path, capsys)
    figures = figures_of({**result, "procedure": name}, cycles, ["u0", "u1"])
    text = "\n".join(figures.lines)
    assert text.startswith(f"{name}: {result['verdict']}")
    assert text.splitlines()[1] == result["verdict_reason"]  # why, right under the verdict
    for line in lines:
        assert line in text, text
    titles = [title for title, _ in figures.plots]
    for wanted in plots:
        assert any(t.startswith(wanted) for t in titles), titles
    for _, series in figures.plots:
        assert series and all(len(s.values) >= 1 for s in series)


def test_a_result_with_unknown_keys_or_none_lists_what_is_there():
    figures = figures_of({"procedure": "future", "verdict": "ok", "cycles": 1, "gain": 0.5, "notes": None,
                          "curve": list(range(100)), "nested": {"a": 1}}, [{"verdict": "ok", "peak_error": [1, 2]}],
                         ["u0"])
    assert figures.lines == ["future: ok, 1 cycles", "gain: 0.5"]
    assert [t for t, _ in figures.plots] == ["peak error per cycle, codes"]
