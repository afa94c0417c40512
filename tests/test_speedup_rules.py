"""The speed-up's pure parts (SPEC §7.2): SP1–SP6, velocity estimation, schedule, cut-off, back-off.

No bus: the `Speedup` procedure is fed the responses of a flow-limited follower, whose
velocity saturates at a known duration — an oracle for where the search must stop.
"""

from __future__ import annotations

import numpy as np
import pytest

from bench.motion import equal_demand_durations, load_motion
from bench.procedures.base import CycleData
from bench.procedures.learn import LearnSettings
from bench.procedures.saturation import SaturationMonitor
from bench.procedures.speedup import Speedup, SpeedupSettings, velshapfac
from bench.procedures.velocity import central_difference, estimate_velocity, filter_lead
from drivers.errors import BadValue

DT = 0.01


def quintic(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


# --- SP6 ---------------------------------------------------------------------------------------

def test_an_exact_quintic_velocity_has_shape_factor_one():
    s = np.linspace(0.0, 1.0, 301)
    v = 30 * s**2 - 60 * s**3 + 30 * s**4  # d/ds of 10s³ − 15s⁴ + 6s⁵: peak 15/8, mean 1
    assert velshapfac(v) == pytest.approx(1.0, abs=2e-3)
    assert velshapfac(-3.7 * v) == pytest.approx(1.0, abs=2e-3)  # any scale and direction
    cubic = 6 * s * (1 - s)  # the cubic law's velocity: its own ratio is 3/2
    assert velshapfac(cubic, law="cubic") == pytest.approx(1.0, abs=2e-3)
    assert velshapfac(cubic) == pytest.approx(1.5 / 1.875, abs=2e-3)


def test_a_flat_topped_velocity_has_a_shape_factor_below_one():
    s = np.linspace(0.0, 1.0, 301)
    v = np.minimum(30 * s**2 - 60 * s**3 + 30 * s**4, 1.2)  # flow-saturated at 1.2
    assert velshapfac(v) < 0.85
    both = velshapfac(np.c_[30 * s**2 - 60 * s**3 + 30 * s**4, v])
    assert both.shape == (2,) and both[0] == pytest.approx(1.0, abs=2e-3) and both[1] < 0.85


def test_velshapfac_rejects_unknown_laws_and_empty_records():
    with pytest.raises(BadValue):
        velshapfac(np.ones(10), law="sinusoid")
    with pytest.raises(BadValue, match="velocity record"):
        velshapfac(np.array([1.0]))


# --- velocity estimation -----------------------------------------------------------------------

def test_central_differences_are_exact_on_a_parabola():
    t = np.arange(50) * DT
    v = central_difference(3.0 * t**2, DT)
    assert v[1:-1] == pytest.approx(6.0 * t[1:-1])


def test_filtered_velocity_with_lead_follows_the_true_velocity_without_the_filter_delay():
    n = 151
    position = 1000 + 768 * quintic(n)
    rng = np.random.default_rng(0)
    noisy = np.rint(position + rng.normal(0, 1.2, n))
    truth = 768 / ((n - 1) * DT) * (30 * np.linspace(0, 1, n) ** 2 - 60 * np.linspace(0, 1, n) ** 3
                                    + 30 * np.linspace(0, 1, n) ** 4)
    led = estimate_velocity(noisy, DT, cutoff_hz=5.0)
    lagged = estimate_velocity(noisy, DT, cutoff_hz=5.0, lead=0)
    raw = central_difference(noisy, DT)
    assert filter_lead(5.0, DT) == 5  # √2 / (2π·5 Hz) = 45 ms
    inner = slice(10, -10)
    assert np.abs(led - truth)[inner].max() < 0.06 * truth.max()
    assert abs(int(np.argmax(led)) - int(np.argmax(truth))) <= 3
    assert int(np.argmax(lagged)) - int(np.argmax(truth)) >= 3  # the delay the lead removes
    assert np.std((raw - truth)[inner]) > 3 * np.std((led - truth)[inner])  # noise filtered
    with pytest.raises(BadValue, match="cut-off"):
        estimate_velocity(noisy, DT, cutoff_hz=60.0)


# --- SP1–SP5 -----------------------------------------------------------------------------------

def test_sp1_to_sp5_follow_vernons_definitions_cycle_by_cycle():
    mon = SaturationMonitor()
    v = np.tile((30 * np.linspace(0, 1, 101) ** 2 * (1 - np.linspace(0, 1, 101)) ** 2)[:, None], (1, 2))
    errors = [np.array([[2.0, -4.0], [-6.0, 4.0]]), np.array([[1.0, -2.0], [-3.0, 2.0]]),
              np.array([[4.0, -1.0], [-2.0, 1.0]])]
    out = [mon.update(e, v) for e in errors]
    assert out[0]["sp1"] == [6.0, 4.0] and out[0]["sp2"] == [4.0, 4.0]
    assert out[0]["sp3"] is None and out[0]["sp4"] is None and out[0]["sp5"] is None
    assert out[1]["sp3"] == [2.0, 2.0] and out[1]["sp4"] is None
    assert out[2]["sp3"] == [0.6667, 2.0]
    assert out[2]["sp4"] == [pytest.approx((2 + 2 / 3) / 2, abs=1e-4), 2.0]
    assert out[2]["sp5"] == pytest.approx(((2 + 2 / 3) / 2 + 2) / 2, abs=1e-4)
    assert out[2]["sp6"] == [pytest.approx(1.0, abs=5e-3)] * 2


# --- the Speedup procedure on a flow-limited follower ------------------------------------------

MOTION = load_motion("vernon-8.11", {"rise": 3.0}).sample(DT)
RANGE = np.ptp(MOTION.codes, axis=0)  # 1268, 1024, 1075 codes (table 8.11 says 768 for swing)
SATURATES_AT_S = 1.15  # the follower's flow limit is the quintic's peak velocity at 1.15 s


def flow_limited(command: np.ndarray) -> np.ndarray:
    """y follows c one sample behind, at most ``limit`` codes per sample on each axis."""
    limit = 1.875 * RANGE / (SATURATES_AT_S / DT)
    y = np.empty(command.shape)
    y[0] = command[0]
    for i in range(1, len(command)):
        y[i] = y[i - 1] + np.clip(command[i - 1] - y[i - 1], -limit, limit)
    return np.rint(y).astype(np.int64)


def drive(proc, plant, cycles: int = 80) -> list[dict]:
    out = []
    for k in range(cycles):
        if proc.done:
            break
        table = proc.plan_cycle(k).table
        response = plant(table)
        out.append(proc.finish_cycle(CycleData(k, table, response, response, 0, DT)))
    return out


def test_speedup_shortens_by_R_until_sp6_drops_then_backs_off_to_the_last_good_duration():
    proc = Speedup(MOTION, SpeedupSettings(R=0.95))
    summaries = drive(proc, flow_limited)
    durations = [s["duration_s"] for s in summaries]
    assert durations[0] == 3.0 and durations[1] == 2.85 and durations[2] == 2.7  # trunc(0.95·n) samples
    assert all(b < a for a, b in zip(durations, durations[1:]))
    sp6 = np.array([s["sp6"] for s in summaries])
    assert np.all(np.abs(sp6[:-1] - 1) < 0.05)  # near 1 while unsaturated
    assert summaries[-1]["verdict"] == "saturated" and sp6[-1].min() < 0.95
    result = proc.result()
    assert result["verdict"] == "saturation-found" and result["chosen_duration"] == durations[-2]
    assert durations[-1] < SATURATES_AT_S <= result["chosen_duration"] + 0.1
    assert result["durations"] == durations and result["sp6"] == sp6.tolist()
    span = MOTION.segment("rise")
    assert len(proc.tuned_table) == len(MOTION.codes) - (span.stop - span.start) + round(durations[-2] / DT)


def test_equal_demand_schedule_follows_eq_8_8():
    proc = Speedup(MOTION, SpeedupSettings(R=0.95, schedule="equal-demand"))
    durations = [s["duration_s"] for s in drive(proc, flow_limited)]
    expected = equal_demand_durations(3.0, 0.95, len(durations))
    assert np.all(np.abs(np.array(durations) - expected) <= DT + 1e-9)


def test_speedup_then_learn_tunes_at_the_chosen_duration():
    learn = LearnSettings(lead=2, bounds=(3, 3, 3), max_cycles=30)
    proc = Speedup(MOTION, SpeedupSettings(R=0.9, learn=learn))
    summaries = drive(proc, lambda c: np.rint(c[0] + 0.9 * (np.roll(c, 1, axis=0) - c[0])).astype(np.int64))
    phases = [s["phase"] for s in summaries]
    first_learn = phases.index("learn")
    assert all(p == "speedup" for p in phases[:first_learn])
    assert {s["duration_s"] for s in summaries[first_learn:]} == {proc.chosen_duration}
    result = proc.result()
    assert result["learn"]["verdict"] == "tuned" and result["cycles_to_tune"] is not None
    assert max(result["final_peak_error"]) < max(summaries[first_learn]["peak_error"])


def test_speedup_never_plans_a_table_beyond_the_rigs_velocity_limits():
    from bench.session import resolve_profile

    proc = Speedup(MOTION, SpeedupSettings(R=0.5), profile=resolve_profile("robot"))
    summaries = drive(proc, lambda c: c)  # a perfect follower never saturates
    assert [s["duration_s"] for s in summaries] == [3.0, 1.5]  # 0.75 s breaks the swing limits
    result = proc.result()
    assert result["chosen_duration"] == 1.5 and result["stop_reason"].startswith("infeasible")
    assert "segment 'rise' axis swing" in result["stop_reason"]  # names what broke


def test_speedup_reports_saturation_on_the_first_cycle():
    proc = Speedup(MOTION.time_scaled("rise", 0.3), SpeedupSettings())
    drive(proc, flow_limited)
    assert proc.result()["verdict"] == "not-found" and proc.result()["chosen_duration"] is None


@pytest.mark.parametrize("settings, match", [
    (SpeedupSettings(R=1.0), "reduction"), (SpeedupSettings(schedule="linear"), "schedule"),
    (SpeedupSettings(cutoff=1.5), "cut-off"), (SpeedupSettings(segment="nope"), "segment"),
    (SpeedupSettings(law="sinusoid"), "law"),
])
def test_speedup_rejects_bad_settings_by_name(settings, match):
    with pytest.raises(BadValue, match=match):
        Speedup(MOTION, settings)
