"""Feasibility of sampled motions against a profile's per-axis limits."""

from __future__ import annotations

import numpy as np
import pytest

from bench.motion import check_feasible, feasibility, load_motion, motion_from_mapping
from drivers.errors import BadValue
from drivers.profile import RigProfile


def demo_profile(max_velocity: float = 40.0, max_acceleration: float = 2000.0, min_code: int = 0) -> RigProfile:
    """Two ±10 V channels like the demo rig, with the limits under test."""
    cal = [[0, -10.0], [4095, 10.0]]
    return RigProfile.from_mapping({
        "rig": {"name": "limits", "plant": "demo", "sample_interval_s": 0.01},
        "adc": {"ref_code": 3900, "ref_tolerance": 40,
                "channel": [{"mux": j, "name": f"y{j}", "unit": "V", "cal": cal} for j in range(2)]},
        "dac": [{"name": f"u{j}", "unit": "V", "cal": cal, "safe_code": 2048, "feedback": f"y{j}",
                 "min_code": min_code, "max_velocity": max_velocity, "max_acceleration": max_acceleration}
                for j in range(2)],
    })


def _rise(duration: float) -> dict:
    return {"motion": {"axes": ["u0", "u1"]}, "start": {"pos": [1548, 2548]},
            "segment": [{"name": "wait", "kind": "dwell", "duration": 0.2},
                        {"name": "rise", "duration": duration, "end": {"pos": [2548, 2048]}}]}


def test_peaks_are_the_laws_own_in_the_channels_unit() -> None:
    sampled = motion_from_mapping(_rise(0.5)).sample(0.01)
    verdict = feasibility(sampled, demo_profile())
    rise_u0 = next(p for p in verdict.peaks if p.segment == "rise" and p.axis == "u0")
    volts = 1000 * 20.0 / 4095  # 1000 codes
    assert rise_u0.unit == "V"
    assert rise_u0.peak_velocity == pytest.approx(1.875 * volts / 0.5, rel=1e-3)
    # the acceleration peak falls between samples: the sampled peak is a hair lower
    assert rise_u0.peak_acceleration == pytest.approx(5.7735 * volts / 0.25, rel=5e-3)
    assert verdict.ok and verdict.errors == []


def test_a_motion_too_fast_for_the_rig_is_refused_naming_segment_axis_and_limit() -> None:
    sampled = motion_from_mapping(_rise(0.5)).sample(0.01)
    with pytest.raises(BadValue, match=r"segment 'rise' axis u0 velocity.*max_velocity 5 V/s"):
        check_feasible(sampled, demo_profile(max_velocity=5.0))
    with pytest.raises(BadValue, match=r"segment 'rise' axis u0 acceleration.*max_acceleration 50 V/s²"):
        check_feasible(sampled, demo_profile(max_acceleration=50.0))


def test_the_non_raising_check_lists_every_broken_limit() -> None:
    sampled = motion_from_mapping(_rise(0.5)).sample(0.01)
    verdict = feasibility(sampled, demo_profile(max_velocity=5.0, max_acceleration=50.0, min_code=1600))
    assert not verdict.ok
    broken = sorted(str(e).split(":")[0] for e in verdict.errors)
    assert broken == ["segment 'rise' axis u0 acceleration", "segment 'rise' axis u0 code",
                      "segment 'rise' axis u0 velocity", "segment 'rise' axis u1 acceleration",
                      "segment 'rise' axis u1 velocity", "segment 'wait' axis u0 code"]


def test_a_slower_rise_passes_where_a_faster_one_fails() -> None:
    profile = demo_profile(max_velocity=10.0)  # the 1000-code rise peaks at 18.3 V/s in 0.5 s, 9.2 in 1 s
    assert not feasibility(motion_from_mapping(_rise(0.5)).sample(0.01), profile).ok
    assert feasibility(motion_from_mapping(_rise(1.0)).sample(0.01), profile).ok


def test_quantisation_of_the_codes_does_not_count_as_acceleration() -> None:
    # 1-code steps every 10 ms would be 10⁴ codes/s² if the codes were differenced
    slow = motion_from_mapping({"motion": {"axes": ["u0", "u1"]}, "start": {"pos": [2000, 2000]},
                                "segment": [{"name": "creep", "duration": 5.0, "end": {"pos": [2010, 2000]}}]})
    verdict = feasibility(slow.sample(0.01), demo_profile(max_acceleration=1.0))
    assert verdict.ok
    # the law's own peak: 5.77 · 10 codes / (5 s)² = 2.3 codes/s² = 0.011 V/s²
    assert max(p.peak_acceleration for p in verdict.peaks) == pytest.approx(5.7735 * 10 / 25 * 20 / 4095, rel=5e-3)


def test_the_shipped_demo_motion_is_feasible_on_the_demo_rig() -> None:
    from drivers.profiles import load_profile

    check_feasible(load_motion("demo").sample(0.01), load_profile("demo"))


def test_without_a_profile_peaks_are_in_codes_and_nothing_is_checked() -> None:
    verdict = feasibility(load_motion("vernon-6.14").sample(0.01))
    rise = [p for p in verdict.peaks if p.segment == "rise"]
    assert verdict.ok and {p.unit for p in rise} == {"codes"}
    np.testing.assert_allclose([p.peak_velocity for p in rise], 1.875 * np.array([1268, 1024, 1075]) / 2.0, rtol=1e-4)


def test_a_profile_with_other_axes_is_refused() -> None:
    with pytest.raises(BadValue, match="axes"):
        feasibility(load_motion("vernon-6.14").sample(0.01), demo_profile())
