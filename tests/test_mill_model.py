"""The mill plant on its own (no bus): modbld fidelity, non-linearities, stand signals, faults, bad input.

Oracles: scipy's ZOH discretisation of the App. B1 transfer functions, written here from the
thesis's own block list; App. D's volt-per-unit scalings through the ±10 V, 12-bit converter
law the profile states (code = 2048 + 204.8·V).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.signal

from drivers.errors import BadValue, ProfileError
from virtual_rig.plants import make_plant
from drivers.profiles import load_profile

PROFILE = load_profile("mill")
MUX = {a.name: a.mux for a in PROFILE.adcs}
CODES_PER_VOLT = 204.8
# App. D: volts per unit of each signal the tests read.
VOLTS_PER = {"TRUPOS": -2e-3, "POSREF": -1e-3, "SERVOI": 1 / 20, "LOAD": 5 / 200, "EXTGER": 10 / 100,
             "ENTGER": 10 / 100, "RTNSN": 10 / 196, "LTNSN": 10 / 196, "ST_SPD": 10 / 350, "PRESS": 1.0,
             "EXTREF": 1.0, "ENTREF": 1.0, "ENTSPD": 10 / 350, "EXTSPD": 10 / 350, "STDREF": 10 / 350,
             "RSLHW": 10 / 1325, "RSRHW": 10 / 1325, "LTREF": -10 / 196, "RTREF": -10 / 196,
             "FIELDI": 5 / 18, "ARM_I": 5 / 1200, "ARM_V": -5 / 580}
QUIET = {"noise_um": 0.0, "eccentricity_um": 0.0, "entry_gauge_um": 0.0, "hardness_pct": 0.0}
LINEAR = {**QUIET, "friction": False, "spool_saturation": False, "tension_load_ratio": 0.0}
UM_PER_DAC_CODE = 1e4 / 2048  # position reference, -1 V/mm


def plant(seed: int = 0, **params):
    profile = dataclasses.replace(PROFILE, plant_params={**PROFILE.plant_params, **params})
    return make_plant(profile, seed)


def value(out: np.ndarray, name: str) -> float:
    """Engineering value of a plant output, by App. D's scaling (not the profile's)."""
    return (out[MUX[name]] - 2048) / CODES_PER_VOLT / VOLTS_PER[name]


def run(p, position_codes, interval_s: float = 0.005, **dacs) -> np.ndarray:
    """Outputs (ticks × 32) for a sequence of position-reference codes, other DACs at their safe codes."""
    codes = PROFILE.safe_codes.copy()
    for index, code in dacs.items():
        codes[int(index[1:])] = code
    rows = []
    for c in position_codes:
        codes[0] = c
        rows.append(p.step(codes, interval_s))
    return np.array(rows)


def modbld(kgap=25.0, wn=2 * np.pi * 60, zeta=1.1, B=1.4e9, kmill=4.5e8, A=0.58, dd=5e6, m=1e5):
    """Closed-loop reference→position transfer function of App. B1, from its four blocks."""
    V = 0.04 * A
    loop_num = np.polymul([kgap * wn**2], [B * A])
    loop_den = np.polymul(np.polymul([1, 2 * zeta * wn, wn**2], [1, 0]), [V * m, dd * V, V * kmill + B * A**2])
    return loop_num, np.polyadd(loop_den, loop_num)


def zoh_response(ref_um: np.ndarray, interval_s: float) -> np.ndarray:
    """modbld's position after each sample interval, the reference held (ZOH) over it."""
    discrete = scipy.signal.cont2discrete(scipy.signal.tf2ss(*modbld()), interval_s, method="zoh")
    # dlsim's y[k] precedes input k; the plant's step k returns the state after input k.
    _, y, _ = scipy.signal.dlsim(discrete, np.append(ref_um, ref_um[-1]))
    return y.ravel()[1:]


def staircase(n: int, seed: int, span: int = 60) -> np.ndarray:
    """Random levels about mid-scale held for 1..12 ticks: excites the whole 0-100 Hz band."""
    rng = np.random.default_rng(seed)
    levels = 2048 + rng.integers(-span, span + 1, n)
    return np.repeat(levels, rng.integers(1, 13, n))[:n]


def test_small_signal_response_is_the_zoh_discretisation_of_modbld():
    """M1: with noise and non-linearities off the plant is modbld, at 200 Hz and at 2 kHz."""
    for interval in (0.005, 0.0005):
        codes = staircase(800, seed=1)
        out = run(plant(**LINEAR), codes, interval)
        ref_um = -(codes - 2048) * UM_PER_DAC_CODE
        expected = zoh_response(ref_um, interval)
        position = np.array([value(o, "TRUPOS") for o in out])
        np.testing.assert_allclose(position, expected, atol=1e-6 * np.abs(ref_um).max())


def test_modbld_is_fifth_order_with_a_one_sample_delay_at_200_hz():
    """M1: the ZOH model is a 5th-order ARX whose first sample after a step barely moves (≈5 ms delay)."""
    num, den = modbld()
    numd, dend, _ = scipy.signal.cont2discrete((num, den), 0.005, method="zoh")
    assert len(dend) - 1 == 5
    out = run(plant(**LINEAR), [2048 - 41] * 20)
    step = np.array([value(o, "TRUPOS") for o in out]) / (41 * UM_PER_DAC_CODE)
    assert step[0] < 0.03 and step[2] > 0.3 and abs(step[-1] - 1) < 0.02


def test_a_known_capsule_position_reads_the_app_d_codes_on_both_position_channels():
    """−1 V/mm reference and −2 V/mm true position: 200.2 µm reads 41 and 82 codes below mid-scale."""
    out = run(plant(**LINEAR), [2048 - 41] * 200)[-1]
    position_um = 41 * UM_PER_DAC_CODE
    assert out[MUX["POSREF"]] == pytest.approx(2048 - position_um * 1e-3 * 1 * CODES_PER_VOLT)
    assert out[MUX["TRUPOS"]] == pytest.approx(2048 - position_um * 1e-3 * 2 * CODES_PER_VOLT, abs=1e-6)
    assert out[MUX["TRUPOS"]] == pytest.approx(2048 - 82, abs=1e-6)


def test_every_channel_reads_the_rolling_operating_point():
    """At rest, every App. D channel shows what the stand is doing, through App. D's own scaling."""
    out = run(plant(**QUIET), [2048] * 20)[-1]
    v = {name: value(out, name) for name in MUX}
    assert set(v) == set(VOLTS_PER)
    stand_mpm = (2487 - 2048) / CODES_PER_VOLT * 35.0  # speed reference, 10 V = 350 m/min
    assert v["STDREF"] == pytest.approx(stand_mpm) and v["ST_SPD"] == pytest.approx(stand_mpm, abs=0.05)
    assert v["EXTSPD"] == pytest.approx(1.05 * v["ST_SPD"], rel=1e-6)  # forward slip
    assert v["ENTSPD"] == pytest.approx(v["EXTSPD"] * 2.0 / 2.5, rel=1e-3)  # mass flow
    assert (v["EXTREF"], v["ENTREF"]) == (pytest.approx(2.0), pytest.approx(2.5))
    assert v["LTREF"] == pytest.approx(80.0, abs=0.01) and v["RTREF"] == pytest.approx(100.0, abs=0.01)
    # scoilr's steady state: the winder damping torque shifts tension off its reference.
    coil_rad_s = {"RSLHW": v["ENTSPD"] / 60 / 0.4, "RSRHW": v["EXTSPD"] / 60 / 0.4}
    assert v["LTNSN"] == pytest.approx(80.0 + 200 * coil_rad_s["RSLHW"] / 0.4 * 1e-3, abs=0.2)
    assert v["RTNSN"] == pytest.approx(100.0 - 200 * coil_rad_s["RSRHW"] / 0.4 * 1e-3, abs=0.2)
    # The winder surface runs rdampt·stress off the strip speed (faster on take-up, slower on pay-off).
    payoff_m_s = v["ENTSPD"] / 60 - 3.8e-9 * v["LTNSN"] * 1e3 / (2.5e-3 * 1.27)
    takeup_m_s = v["EXTSPD"] / 60 + 3.8e-9 * v["RTNSN"] * 1e3 / (2.0e-3 * 1.27)
    rpm_per_m_s = 60 / (2 * np.pi) / 0.4 * 8.5  # 0.4 m coil, 8.5:1 gear
    assert v["RSLHW"] == pytest.approx(payoff_m_s * rpm_per_m_s, rel=1e-3)
    assert v["RSRHW"] == pytest.approx(takeup_m_s * rpm_per_m_s, rel=1e-3)
    assert v["LOAD"] == pytest.approx(300.0, abs=0.01)
    assert v["TRUPOS"] == v["POSREF"] == v["PRESS"] == v["SERVOI"] == v["EXTGER"] == v["ENTGER"] == 0.0
    assert v["FIELDI"] == pytest.approx(18.0, abs=0.01)
    assert v["ARM_V"] == pytest.approx(100 * v["ST_SPD"] / 60 / 0.25, rel=1e-3)
    rolling_torque = 300 * 9806.65 * 0.04 - (v["RTNSN"] - v["LTNSN"]) * 1e3 * 0.25
    assert v["ARM_I"] == pytest.approx((rolling_torque + 100 * v["ST_SPD"] / 60 / 0.25) / 200, rel=1e-3)


def test_spool_saturation_clips_the_servo_current_and_limits_the_capsule_speed():
    step = [2048 - 102] * 60  # 498 µm
    clipped = run(plant(**{**LINEAR, "spool_saturation": True}), step)
    free = run(plant(**LINEAR), step)
    current = np.array([value(o, "SERVOI") for o in clipped])
    assert current.max() == pytest.approx(50.0)  # the rated current, App. D 2.5 V
    assert np.sum(current > 49.99) >= 3
    assert max(value(o, "SERVOI") for o in free) > 200.0
    # While clipped the capsule moves at the rated flow over the area (less the mill spring's share).
    position = np.array([value(o, "TRUPOS") for o in clipped])
    saturated = np.flatnonzero(current > 49.99)
    speed = np.diff(position[saturated[1]:saturated[-1]]) / 0.005
    kh = 1.4e9 * 0.58**2 / 0.0232
    assert np.median(speed) == pytest.approx(2.5e-3 / 0.58 * 1e6 * kh / (kh + 4.5e8), rel=0.03)
    assert abs(position[-1] - 498.0) < 1.0  # and still arrives


def test_friction_holds_a_small_step_that_the_frictionless_loop_follows():
    step = [2048] * 20 + [2047] * 40  # one DAC code, 4.9 µm
    held = np.array([value(o, "TRUPOS") for o in run(plant(**{**LINEAR, "friction": True}), step)])
    free = np.array([value(o, "TRUPOS") for o in run(plant(**LINEAR), step)])
    assert np.all(np.abs(held[20:25]) < 0.01)  # stuck for 25 ms while the pressure builds
    assert free[24] > 0.6 * UM_PER_DAC_CODE
    assert abs(held[-1] - UM_PER_DAC_CODE) < 1.0  # then it breaks away and lands near the reference


def test_capsule_friction_shows_as_pressure_hysteresis():
    """On a 977 µm/s ramp up and down, the oil force at a given position differs by 2·(Coulomb + damping)."""
    ramp = np.concatenate([np.arange(2048, 2007, -1), np.full(40, 2007), np.arange(2007, 2049), np.full(40, 2048)])
    speed = UM_PER_DAC_CODE / 0.005 * 1e-6  # m/s
    positions = np.linspace(60.0, 140.0, 9)
    for friction, coulomb_n in ((True, 60e3), (False, 0.0)):
        out = run(plant(**{**LINEAR, "friction": friction}), ramp)
        x = np.array([value(o, "TRUPOS") for o in out])
        force_t = np.array([value(o, "PRESS") for o in out])
        up, down = slice(10, 35), slice(115, 90, -1)
        gap = np.interp(positions, x[up], force_t[up]) - np.interp(positions, x[down], force_t[down])
        expected_t = 2 * (coulomb_n + 5e6 * speed) / 9806.65
        assert np.mean(gap) == pytest.approx(expected_t, rel=0.25 if friction else 0.05)


def test_transducer_noise_has_the_configured_spread_and_is_seeded():
    a = run(plant(seed=3, **{**LINEAR, "noise_um": 1.0}), [2048] * 2000)
    b = run(plant(seed=3, **{**LINEAR, "noise_um": 1.0}), [2048] * 2000)
    c = run(plant(seed=4, **{**LINEAR, "noise_um": 1.0}), [2048] * 2000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    measured = np.array([value(o, "TRUPOS") for o in a])
    assert np.std(measured) == pytest.approx(1.0, rel=0.15)  # fed back, so the loop follows some of it


def test_reset_repeats_the_same_run():
    p = plant(seed=2)
    first = run(p, staircase(300, seed=5))
    p.reset()
    np.testing.assert_array_equal(run(p, staircase(300, seed=5)), first)


def test_gaugemeter_exit_gauge_is_gap_change_plus_load_change_over_mill_modulus():
    """Closing the capsule 200 µm thins the strip by 200 µm less the extra housing stretch."""
    out = run(plant(**LINEAR), [2048 - 41] * 200)
    x = value(out[-1], "TRUPOS")
    load_change_t = value(out[-1], "LOAD") - 300.0  # the profile's operating load
    assert load_change_t * 9806.65 == pytest.approx(4.5e8 * x * 1e-6, rel=1e-3)
    assert value(out[-1], "EXTGER") == pytest.approx(-x + load_change_t * 9806.65 / 4.41e9 * 1e6, abs=0.05)


def test_tension_feeds_back_on_load_and_exit_gauge():
    """More front tension draws the strip out: lower load, thinner gauge (Groves §2.1)."""
    quiet = {**QUIET, "friction": False}
    base = run(plant(**quiet), [2048] * 400)
    pulled = run(plant(**quiet), [2048] * 400, d3=PROFILE.dacs[3].safe_code - 250)  # +24 kN reference
    assert value(pulled[-1], "RTNSN") - value(base[-1], "RTNSN") == pytest.approx(23.9, abs=1.5)
    assert value(pulled[-1], "LOAD") < value(base[-1], "LOAD") - 0.5
    assert value(pulled[-1], "EXTGER") < value(base[-1], "EXTGER") - 0.01


def test_main_drive_follows_a_speed_step_and_the_strip_goes_slack_then_recovers():
    """sdrive follows a reference step; the take-up lags it, so front tension dips (scoilr, fig. 2.8)."""
    speed_up = PROFILE.dacs[1].safe_code + 100  # +17 m/min
    out = run(plant(**QUIET), [2048] * 2400, d1=speed_up)  # 12 s
    speed = np.array([value(o, "ST_SPD") for o in out])
    tension = np.array([value(o, "RTNSN") for o in out])
    target = (speed_up - 2048) / CODES_PER_VOLT * 35.0
    assert abs(speed[-1] - target) < 0.5
    assert tension.min() < tension[0] - 1.0
    assert tension.min() >= 0.0  # tension only pulls
    assert abs(tension[-1] - tension[0]) < 1.0


def test_torque_limit_and_anti_windup_bound_a_large_speed_step():
    p = plant(**QUIET)
    run(p, [2048] * 600, d1=4095)  # to 350 m/min: far beyond what the torque allows in 3 s
    assert p.drive.torque <= p.drive.torque_limit() + 1.0
    assert p.drive.integral * p.params.krvi < 2 * p.params.torque_max


def test_spike_fault_adds_counted_spikes_to_the_chosen_channel():
    p = plant(**LINEAR)
    p.inject_fault("spike", {"rate": 0.05, "size": 30.0, "channel": float(MUX["LOAD"])})
    clean = run(plant(**LINEAR), [2048] * 1000)
    spiked = run(p, [2048] * 1000)
    jumps = np.flatnonzero(np.abs(spiked[:, MUX["LOAD"]] - clean[:, MUX["LOAD"]]) > 29)
    assert p.fault_counts()["spike"] == len(jumps) > 20
    np.testing.assert_array_equal(np.delete(spiked, MUX["LOAD"], axis=1), np.delete(clean, MUX["LOAD"], axis=1))


def test_spike_at_a_tick_and_valve_stick_freeze_the_loop():
    p = plant(**LINEAR)
    p.inject_fault("spike", {"tick": 5})
    p.inject_fault("valve-stick", {"tick": 20, "ticks": 30})
    out = run(p, [2048] * 21 + [2048 - 41] * 80)
    position = np.array([value(o, "TRUPOS") for o in out])
    assert out[5, MUX["TRUPOS"]] - out[4, MUX["TRUPOS"]] == pytest.approx(40.0, abs=0.01)
    assert np.all(np.abs(position[21:50]) < 0.01)  # the spool does not move: the reference step is lost
    assert abs(position[-1] - 41 * UM_PER_DAC_CODE) < 0.5  # and is followed once it frees
    assert p.fault_counts() == {"spike": 1, "valve-stick": 1, "plant-change": 0}


def test_plant_change_retunes_the_loop_mid_run_from_its_present_state():
    """A doubled loop gain from tick 100 on: the same step is followed faster, the state carries over."""
    step = [2048] * 100 + [2048 - 41] * 60
    base = np.array([value(o, "TRUPOS") for o in run(plant(**LINEAR), step)])
    p = plant(**LINEAR)
    p.inject_fault("plant-change", {"kgap": 50.0, "tick": 100})
    changed = np.array([value(o, "TRUPOS") for o in run(p, step)])
    np.testing.assert_array_equal(changed[:100], base[:100])  # nothing changes before the trigger
    half = 0.5 * 41 * UM_PER_DAC_CODE
    assert np.argmax(changed[100:] > half) < np.argmax(base[100:] > half)  # faster rise with twice the gain
    assert p.fault_counts()["plant-change"] == 1
    p.reset()
    np.testing.assert_array_equal([value(o, "TRUPOS") for o in run(p, step)][:100], base[:100])
    with pytest.raises(BadValue, match="plant-change"):
        plant(**LINEAR).inject_fault("plant-change", {"tick": 5})


@pytest.mark.parametrize("override, key", [
    ({"kmill_typo": 1.0}, "plant.kmill_typo"),
    ({"mass": -1e5}, "plant.mass"),
    ({"area": 0.0}, "plant.area"),
    ({"noise_um": "loud"}, "plant.noise_um"),
    ({"friction": 1}, "plant.friction"),
    ({"mill_modulus": 1e8}, "plant.mill_modulus"),
    ({"coulomb_kn": 200.0}, "plant.coulomb_kn"),
    ({"rated_current_ma": 250.0}, "plant.rated_current_ma"),  # beyond SERVOI's ±200 mA
    ({"load_t": 500.0}, "plant.load_t"),  # beyond LOAD's 400 t
])
def test_bad_plant_parameters_name_the_key(override, key):
    with pytest.raises(ProfileError) as err:
        plant(**override)
    assert err.value.what == f"mill.toml: {key}"


def test_channels_the_plant_cannot_serve_are_refused():
    renamed = dataclasses.replace(PROFILE, adcs=(dataclasses.replace(PROFILE.adcs[0], name="SPEED"),))
    with pytest.raises(ProfileError, match="adc.channel\\[0\\].name"):
        make_plant(renamed)
    wrong_unit = dataclasses.replace(PROFILE, adcs=(dataclasses.replace(PROFILE.adcs[0], unit="rad/s"),))
    with pytest.raises(ProfileError, match="adc.channel\\[0\\].unit"):
        make_plant(wrong_unit)
    with pytest.raises(ProfileError, match="dac"):
        make_plant(dataclasses.replace(PROFILE, dacs=PROFILE.dacs[:1]))


@pytest.mark.parametrize("name, params", [
    ("jam", {"tick": 1}),
    ("spike", {"tick": 1, "colour": 2}),
    ("spike", {"size": 3}),  # no trigger
    ("spike", {"tick": 1, "channel": 31}),
    ("valve-stick", {"tick": 1, "channel": 1}),
    ("valve-stick", {"tick": 1, "ticks": 0}),
    ("spike", {"rate": 2.0}),
])
def test_bad_faults_are_refused(name, params):
    with pytest.raises(BadValue):
        plant().inject_fault(name, params)


def test_a_non_positive_interval_is_refused():
    with pytest.raises(BadValue, match="interval_s"):
        plant().step(PROFILE.safe_codes, 0.0)


@pytest.mark.parametrize("interval_s", [0.005, 0.0005], ids=["200Hz", "2kHz"])
def test_bench_plant_2000_ticks(benchmark, interval_s):
    """Plant only, default profile (every non-linearity and disturbance on), a ±25 µm PRBS-like input."""
    p = plant()
    codes = np.tile(PROFILE.safe_codes, (2000, 1))
    codes[:, 0] = 2048 + 5 * np.repeat(np.sign(np.random.default_rng(0).standard_normal(1000)), 2)

    def ticks():
        for c in codes:
            p.step(c, interval_s)

    benchmark(ticks)
