"""Fuzzing the user-written files (SPEC §4, §6.3, §12): rig profiles and motion files.

Each shipped file, parsed, is mutated (values replaced by random TOML values — NaN and
infinity included —, keys deleted, unknown keys added) and fed to its reader. The outcome
is either a valid object or a `BadValue` (`ProfileError` for profiles) naming the file and
key — never another exception. For profiles the plant is built and stepped too, since each
plant checks its own ``[plant]`` table, and a plant that accepted a value must step finitely.
"""

from __future__ import annotations

import copy
import tomllib
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.motion.loader import MOTIONS_DIR, motion_from_mapping
from drivers.errors import BadValue, ProfileError
from drivers.profile import RigProfile
from virtual_rig.plants import make_plant
from drivers.profiles import HERE as PROFILES_DIR

FUZZ = settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])

VALUES = st.one_of(
    st.integers(-2**70, 2**70), st.integers(-5, 5000), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=6), st.booleans(),
    st.lists(st.integers(-10, 5000) | st.floats(allow_nan=True) | st.text(max_size=2), max_size=3),
    st.lists(st.lists(st.integers(-10, 5000) | st.floats(), max_size=3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers() | st.text(max_size=2), max_size=2),
)
KEYS = st.text(max_size=4) | st.sampled_from(["name", "unit", "mux", "cal", "axis1", "pos", "law", "degree"])


def _paths(obj: Any, prefix: tuple = ()) -> list[tuple]:
    """Every place in a parsed TOML document: table keys and list indexes."""
    out = [prefix]
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for key, value in items:
        out += _paths(value, prefix + (key,))
    return out


@st.composite
def mutated(draw: st.DrawFn, base: dict, max_mutations: int = 3) -> dict:
    """``base`` with 1..``max_mutations`` values replaced, keys deleted or unknown keys added."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, max_mutations))):
        path = draw(st.sampled_from(_paths(doc)[1:]))
        parent = doc
        for part in path[:-1]:
            parent = parent[part]
        action = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
        if action == "replace":
            parent[path[-1]] = draw(VALUES)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent, dict):
            parent[draw(KEYS)] = draw(VALUES)
        else:
            parent.append(draw(VALUES))
    return doc


def _load(path) -> dict:
    return tomllib.loads(path.read_text())


# --- rig profiles ---------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["demo", "robot", "mill"])
def test_mutated_profile_is_valid_or_a_profile_error(name):
    base = _load(PROFILES_DIR / f"{name}.toml")

    @FUZZ
    @given(doc=mutated(base))
    def check(doc):
        try:
            profile = RigProfile.from_mapping(doc, source=f"{name}.toml")
        except ProfileError as exc:
            assert exc.what.startswith(f"{name}.toml: ")
            return
        try:
            plant = make_plant(profile, 0)
        except BadValue as exc:  # ProfileError from robot and mill, BadValue from demo and the registry
            assert exc.what.startswith(f"{name}.toml: ")
            return
        out = plant.step(profile.safe_codes, profile.sample_interval_s)
        assert np.all(np.isfinite(out)), "a [plant] value the plant accepted made it step to NaN or infinity"

    check()


@pytest.mark.parametrize("table, key, value", [
    ("adc", "channel", 7),                       # a number where a list of tables goes: TypeError
    ("adc.channel", 0, ""),                      # an empty string where a table goes: AttributeError
    ("dac", 0, []),                              # a list where a table goes
    ("dac.0", "feedback", {"a": 1}),             # an unhashable feedback name: TypeError
    ("", "plant", 5),                            # dict(5): TypeError
    ("", "plant", "ab"),                         # dict("ab"): ValueError
    ("dac.0", "cal", [[0, "nan"], [4095, 1]]),   # float("nan") used to pass as a calibration point
    ("dac.0", "cal", [[0, float("inf")], [4095, 1]]),
    ("rig", "default_motion", 3),                # later a Path(3): TypeError
    ("dac.0", "unit", ["V"]),
])
def test_regression_profile_shapes_are_profile_errors(table, key, value):
    doc = _load(PROFILES_DIR / "demo.toml")
    parent = doc
    for part in filter(None, table.split(".")):
        parent = parent[int(part)] if part.isdigit() else parent[part]
    parent[key] = value
    with pytest.raises(ProfileError) as info:
        RigProfile.from_mapping(doc, source="demo.toml")
    assert info.value.what.startswith("demo.toml: ")


@pytest.mark.parametrize("rig, plant, expected", [
    ("demo", {"tau_s": float("nan")}, "demo.toml: plant.tau_s"),
    ("demo", {"noise_codes": float("inf")}, "demo.toml: plant.noise_codes"),
    ("robot", {"supply_pa": float("nan")}, "robot.toml: plant.supply_pa"),
    ("robot", {"axis2": {"viscous": float("inf")}}, "robot.toml: plant.axis2.viscous"),
])
def test_regression_non_finite_plant_values_are_rejected(rig, plant, expected):
    # `value < 0` and `value <= 0` are False for NaN: NaN reached the physics unchecked.
    doc = _load(PROFILES_DIR / f"{rig}.toml")
    doc["plant"] = {**doc.get("plant", {}), **plant}
    profile = RigProfile.from_mapping(doc, source=f"{rig}.toml")
    with pytest.raises(BadValue) as info:
        make_plant(profile, 0)
    assert info.value.what == expected


def test_robot_flow_knee_may_still_be_infinite():
    doc = _load(PROFILES_DIR / "robot.toml")
    doc.setdefault("plant", {}).setdefault("axis1", {})["flow_knee"] = float("inf")
    make_plant(RigProfile.from_mapping(doc, source="robot.toml"), 0)  # "no droop", as axis 3's default


# --- motion files ---------------------------------------------------------------------------------

MOTIONS = ["demo", "soak", "vernon-6.14", "vernon-7.22", "vernon-5.14", "mill-step"]


@pytest.mark.parametrize("name", MOTIONS)
def test_mutated_motion_is_valid_or_a_bad_value(name):
    base = _load(MOTIONS_DIR / f"{name}.toml")

    @FUZZ
    @given(doc=mutated(base))
    def check(doc):
        try:
            motion_from_mapping(doc, source=f"{name}.toml")
        except BadValue as exc:
            assert exc.what.startswith(f"{name}.toml: ")

    with np.errstate(all="ignore"):  # huge random durations overflow T**k; the result is still checked
        check()


@pytest.mark.parametrize("where, value", [
    (("motion", "axes"), ["u0", []]),            # set() of an unhashable axis name: TypeError
    (("motion", "axes"), ["u0", {"a": 1}]),
    (("motion", "law"), ["quintic"]),            # `law not in LAWS` on a list: TypeError
    (("segment", 1, "law"), {"v": 1}),
])
def test_regression_unhashable_motion_fields_are_bad_values(where, value):
    doc = _load(MOTIONS_DIR / "demo.toml")
    parent = doc
    for part in where[:-1]:
        parent = parent[part]
    parent[where[-1]] = value
    with pytest.raises(BadValue) as info:
        motion_from_mapping(doc, source="demo.toml")
    assert info.value.what.startswith("demo.toml: ")
