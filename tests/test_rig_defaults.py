"""Per-rig procedure defaults (`[defaults.<procedure>]` in a rig profile): checked, applied, and runnable.

Every shipped rig × every procedure is run from the command line in lockstep with nothing
but the defaults (and a cap on its cycles where the procedure has one), and must end in a
result, passed or failed (exit 0 or 1), never a refusal of its settings (2) or a rig that
could not be reached (3).
"""

from __future__ import annotations

import json

import pytest

from bench.cli import main
from bench.procedures import REGISTRY, spec, specs
from drivers.errors import BadValue
from drivers.profile import RigProfile
from drivers.profiles import load_profile, shipped
from logs.reader import RunReader
from tui.options import option_fields

# Only cycle caps: the procedure's own count where it has one, else the run's hard cap
# (a sweep then ends with `cycle-limit`, exit 1: a result, not a refusal).
_CAPS = {
    "play": ["--cycles", "1"],
    "learn": ["--learn-cycles", "2"],
    "speedup": ["--speedup-cycles", "2"],
    "mracs": ["--cycles", "1"],
    "sweep": ["--max-cycles", "2"],
    "identify": [],
    "selftune": [],
}
_FAST = {("demo", name) for name in REGISTRY} | {("mill", "play"), ("mill", "mracs")}


def test_every_shipped_defaults_table_names_a_procedure_and_its_settings():
    for rig in shipped():
        profile = load_profile(rig)
        assert set(profile.procedure_defaults) <= set(REGISTRY), rig
        for name in profile.procedure_defaults:
            assert spec(name).defaults_on(profile), (rig, name)  # checked, and not empty


def test_a_bad_key_or_value_in_a_defaults_table_is_named():
    base = load_profile("demo")
    data = {"rig": {"name": "t", "plant": "demo", "sample_interval_s": 0.01},
            "adc": {"ref_code": 3900, "ref_tolerance": 40,
                    "channel": [{"mux": 0, "name": "y0", "unit": "V", "cal": [[0, -10.0], [4095, 10.0]]}]},
            "dac": [{"name": "u0", "unit": "V", "cal": [[0, -10.0], [4095, 10.0]], "safe_code": 2048,
                     "feedback": "y0"}]}
    assert base.procedure_defaults["selftune"]["hz"] == 5.0
    typo = RigProfile.from_mapping({**data, "defaults": {"identify": {"amplitud": 2.0}}}, source="t.toml")
    with pytest.raises(BadValue, match=r"t.toml: defaults.identify.amplitud"):
        spec("identify").defaults_on(typo)
    out_of_range = RigProfile.from_mapping({**data, "defaults": {"play": {"cycles": 0}}}, source="t.toml")
    with pytest.raises(BadValue, match=r"defaults.play.cycles.*at least 1"):
        spec("play").defaults_on(out_of_range)


def test_the_profile_default_applies_and_what_is_typed_wins():
    selftune = spec("selftune")
    robot = load_profile("robot")
    assert selftune.make_settings({}, robot).amplitude == 0.05
    assert selftune.make_settings({"amplitude": 0.1}, robot).amplitude == 0.1
    assert selftune.make_settings({}, load_profile("mill")).amplitude == selftune.make_settings({}).amplitude
    form = {f.dest: f for f in option_fields(selftune, robot)}  # the console tab's initial text
    assert form["amplitude"].default_text == "0.05" and form["hz"].default_text == "1"


@pytest.mark.parametrize("rig,name", [
    pytest.param(rig, s.name, marks=[] if (rig, s.name) in _FAST else [pytest.mark.slow], id=f"{rig}-{s.name}")
    for rig in ("demo", "robot", "mill") for s in specs()])
def test_defaults_run_to_a_result_on_every_shipped_rig(rig, name, tmp_path, capsys):
    code = main(["run", name, "--rig", rig, "--quiet", "--json", "--out", str(tmp_path / "run.mcap"), *_CAPS[name]])
    out, err = capsys.readouterr()
    assert code in (0, 1), err
    result = json.loads(out)
    assert result["verdict"] not in ("refused", "fault"), (result["verdict"], err)
    print(f"{rig} {name}: exit {code}, verdict {result['verdict']}, cycles {result['cycles']}")
    # The error fields the console converts to units: per-axis numbers in the cycles logged.
    with RunReader(tmp_path / "run.mcap") as reader:
        summaries = reader.cycles()
    fields, axes = spec(name).error_fields, len(load_profile(rig).axes)
    reported = {k: c[k] for c in summaries for k in fields if k in c}
    assert bool(reported) == bool(fields), f"none of {fields} in {name}'s cycles"
    assert all(v is None or (isinstance(v, list) and len(v) == axes) for v in reported.values()), reported


def test_help_after_rig_shows_that_rigs_defaults(capsys):
    """`bench run selftune --rig robot --help`: the robot profile's amplitude, not the declared 10."""
    shown = {}
    for rig in ("robot", None):
        with pytest.raises(SystemExit) as exit_:
            main(["run", "selftune", *(["--rig", rig] if rig else []), "--help"])
        assert exit_.value.code == 0
        text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help lines
        shown[rig] = text.split("--amplitude AMPLITUDE ", 2)[-1].split(")", 1)[0]
        assert f"on rig '{rig or 'demo'}'" in text
    assert shown["robot"].endswith("default 0.05")
    assert shown[None].endswith("default 0.5")  # the demo rig is the default rig
