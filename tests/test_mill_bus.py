"""The mill rig through the real bus: embedded virtual node, python-can virtual channel, lockstep.

What the bench sees is codes after the node's 12-bit ADC, so the tolerances here are the
converter's: half a code (1.22 µm on the −2 V/mm true-position channel).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.cli import main as bench_main
from bench.session import open_rig
from drivers.errors import BadValue
from test_mill_model import LINEAR, UM_PER_DAC_CODE, staircase, zoh_response

TRUPOS_CODES_PER_UM = -2e-3 * 204.8  # App. D −2 V/mm through code = 2048 + 204.8·V


def exchange_all(rig, position_codes) -> np.ndarray:
    """Scan codes (ticks × channels, profile order) for a sequence of position-reference codes."""
    codes = [int(c) for c in rig.profile.safe_codes]
    rows = []
    for c in position_codes:
        codes[0] = int(c)
        rows.append(rig.iface.exchange(codes).codes)
    return np.array(rows)


def column(rig, name: str) -> int:
    return [a.name for a in rig.profile.adcs].index(name)


@pytest.mark.parametrize("interval_s", [0.005, 0.0005], ids=["200Hz", "2kHz"])
def test_small_signal_response_through_the_bus_is_modbld_within_half_a_code(interval_s):
    """M1 through the bus: lockstep scans equal the ZOH model to the ADC's rounding (½ code = 1.22 µm)."""
    codes = staircase(600, seed=7)
    with open_rig("mill", seed=0, mode="lockstep", interval_s=interval_s, plant_params=LINEAR) as rig:
        scans = exchange_all(rig, codes)
        trupos, posref = scans[:, column(rig, "TRUPOS")], scans[:, column(rig, "POSREF")]
    expected = 2048 + TRUPOS_CODES_PER_UM * zoh_response(-(codes - 2048) * UM_PER_DAC_CODE, interval_s)
    assert np.max(np.abs(trupos - expected)) <= 0.5 + 1e-9
    np.testing.assert_array_equal(posref, codes)  # same −1 V/mm scaling as the DAC: the code comes back


def test_a_known_capsule_position_shows_its_codes_and_value_on_both_position_channels():
    with open_rig("mill", seed=0, plant_params=LINEAR) as rig:
        codes = [int(c) for c in rig.profile.safe_codes]
        codes[0] = 2048 - 41
        for _ in range(200):
            scan = rig.iface.exchange(codes)
        ref, true = column(rig, "POSREF"), column(rig, "TRUPOS")
        assert (scan.codes[ref], scan.codes[true]) == (2048 - 41, 2048 - 82)
        assert scan.values[ref] == pytest.approx(41 * UM_PER_DAC_CODE)
        assert scan.values[true] == pytest.approx(41 * UM_PER_DAC_CODE)


def test_saturation_clips_the_servo_current_seen_on_the_bus():
    with open_rig("mill", plant_params={**LINEAR, "spool_saturation": True}) as rig:
        scans = exchange_all(rig, [2048 - 102] * 40)  # 498 µm asks for 249 mA
        current = rig.profile.adc("SERVOI").cal.to_value(scans[:, column(rig, "SERVOI")])
    assert current.max() == pytest.approx(50.0, abs=0.1)  # the rated current; one code is 0.098 mA
    assert np.sum(current > 49.9) >= 3


def test_friction_holds_a_small_step_seen_on_the_bus():
    with open_rig("mill", plant_params={**LINEAR, "friction": True}) as rig:
        scans = exchange_all(rig, [2048] * 10 + [2047] * 40)
        true = scans[:, column(rig, "TRUPOS")]
    assert np.all(true[10:15] == 2048)  # 25 ms without a code's movement
    assert abs(true[-1] - (2048 - 2)) <= 1  # one DAC code is two true-position codes


def test_quantisation_shows_in_small_signals():
    """A ±1-code reference (±4.9 µm) spans a handful of codes; the rounding error is ±½ code, uniform."""
    levels = 2048 + np.repeat(np.sign(np.random.default_rng(3).standard_normal(300)), 2).astype(int)
    with open_rig("mill", plant_params=LINEAR) as rig:
        true = exchange_all(rig, levels)[:, column(rig, "TRUPOS")]
    exact = 2048 + TRUPOS_CODES_PER_UM * zoh_response(-(levels - 2048) * UM_PER_DAC_CODE, 0.005)
    error = true - exact
    assert len(np.unique(true)) <= 7
    assert np.max(np.abs(error)) <= 0.5 + 1e-9
    assert np.std(error) == pytest.approx(1 / np.sqrt(12), rel=0.15)  # a uniform ±½-code error
    assert np.std(error) > 0.15 * np.std(exact)  # ... that is not small beside this signal


def test_injected_spikes_are_counted_and_each_is_visible():
    codes = staircase(1500, seed=9, span=5)
    with open_rig("mill", seed=5, plant_params=LINEAR) as rig:
        clean = exchange_all(rig, codes)
    with open_rig("mill", seed=5, plant_params=LINEAR, faults=["spike:rate=0.01,size=60"]) as rig:
        spiked = exchange_all(rig, codes)
        injected = rig.node.fault_counts()["spike"]
        true = column(rig, "TRUPOS")
    detected = int(np.sum(np.abs(spiked[:, true] - clean[:, true]) >= 59))
    assert injected == detected > 5


def test_a_fault_the_mill_does_not_know_is_refused_when_the_rig_opens():
    with pytest.raises(BadValue, match="spike"):
        with open_rig("mill", faults=["jam:tick=3"]):
            pass


def test_cli_play_runs_the_default_motion_and_counts_the_plant_faults(capsys, tmp_path):
    """`bench run play --rig mill`: Groves's ±10 µm square wave, with a spike and a valve stick armed."""
    assert bench_main(["run", "play", "--rig", "mill", "--cycles", "1", "--json", "--quiet",
                       "--fault", "spike:tick=200", "--fault", "valve-stick:tick=30,ticks=10",
                       "--out", str(tmp_path / "play.mcap")]) == 0
    result = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # The spike spoils the few samples around it, not the cycle: kept with them marked bad (issue 24).
    assert result["rig"] == "mill" and result["ticks"] == 401 and result["cycles_attempted"] == 1
    assert result["injected"]["valve-stick"] == 1
    assert result["faults"]["spike"]["detected"] == result["injected"]["spike"] == 1
