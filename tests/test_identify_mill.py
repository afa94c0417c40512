"""`identify` on the mill rig through the runner, and the procedure alone on arrays (Groves §3.3–3.4).

The oracle for the rig's model is SPEC §5.2's position loop (Groves App. B1, ``modbld.m``) ZOH-
discretised by scipy; for the procedure alone, data simulated by scipy from a known ARX model.
The full experiment table (3 kHz clock, 12 µm, 100/200 µm, a non-integer clock ratio) is in
``docs/mill-experiments.md`` as `bench run identify` command lines; the suite keeps the
representative cases.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import scipy.signal

from bench.cli import main
from bench.control import judge_clock, significant_length
from bench.procedures.base import CycleData
from bench.procedures.identify import Identify, IdentifySettings, clock_from_hold
from bench.runner import Runner
from bench.session import open_rig
from drivers.errors import BadValue
from drivers.profiles import load_profile

FS = 200.0


def modbld_zoh(fs: float = FS):
    """``(num, den)`` in z⁻¹ of SPEC §5.2's reference→position loop, ZOH at ``fs``."""
    kgap, wn, zeta, bulk, kmill, area, dd, m = 25.0, 2 * np.pi * 60, 1.1, 1.4e9, 4.5e8, 0.58, 5e6, 1e5
    v = 0.04 * area
    forward = [kgap * wn**2 * bulk * area]
    den = np.polymul(np.polymul([1, 2 * zeta * wn, wn**2], [1, 0]), [v * m, dd * v, v * kmill + bulk * area**2])
    num, den, _ = scipy.signal.cont2discrete((forward, np.polyadd(den, forward)), 1 / fs, method="zoh")
    return num.ravel(), den


def run_identify(settings: IdentifySettings, interval_s: float | None = None, seed: int = 0) -> tuple[Identify, dict]:
    """`Identify` of the mill's position loop through the runner; the procedure and the run's result."""
    with open_rig("mill", seed=seed, interval_s=interval_s) as rig:
        (dac, feedback), = rig.profile.axes
        proc = Identify(settings, dac, feedback, 1 / rig.iface.interval_s, list(rig.iface.channels), [dac.safe_code])
        return proc, Runner(rig, proc).run()


@pytest.fixture(scope="module")
def groves():
    """Groves's test that worked: 9 stages, 100 Hz clock at 200 Hz, ±25 µm, SERVOI watched."""
    proc, result = run_identify(IdentifySettings(saturation=("SERVOI", 50.0)))
    return proc, result


def test_100_hz_clock_at_200_hz_and_25_um_gives_a_validated_arx_5_5(groves):
    proc, result = groves
    assert result["verdict"] == "ok" and result["cycles"] == 2
    na, nb, nk = result["order"]
    assert (na, nb) == (5, 5) and nk in (1, 2)
    assert result["fit_pct"] > 75.0  # cross-validation: simulated output on the second record
    assert result["dc_gain"] == pytest.approx(1.0, abs=0.03)  # unity-feedback position loop
    assert not result["saturation_estimation"]["saturated"]
    # The model's frequency response against the plant's, over Groves's 0–30 Hz.
    freqs = np.linspace(1.0, 30.0, 30)
    num, den = modbld_zoh()
    truth = scipy.signal.freqz(num, den, worN=freqs, fs=FS)[1]
    model = scipy.signal.freqz(np.r_[np.zeros(nk), result["b"]], np.r_[1.0, result["a"]], worN=freqs, fs=FS)[1]
    # Gain within 8 %; the phase lags modbld's by less than one more sample of delay: at
    # 25 µm the capsule's stiction holds the ram about 4 ms before it moves.
    np.testing.assert_array_less(np.abs(np.abs(model) / np.abs(truth) - 1.0), 0.08)
    lag_deg = -np.degrees(np.angle(model / truth))
    np.testing.assert_array_less(lag_deg, 360.0 * freqs / FS)
    np.testing.assert_array_less(-5.0, lag_deg)
    # The correlation estimate of the impulse response agrees with the model's own.
    assert result["impulse_mismatch_pct"] < 20.0
    assert result["autocorrelation_sidelobe_pct"] < 1e-9  # integer hold: two-valued autocorrelation


def test_result_model_and_messages_are_plain_finite_json(groves):
    proc, result = groves
    text = json.dumps(result, allow_nan=False)  # raises on a NaN or an infinity
    assert json.loads(text)["order"] == result["order"]
    model = proc.model()
    assert model["order"] == result["order"] and model["sample_hz"] == FS
    assert model["input"] == {"channel": "position_ref", "unit": "um"}
    json.dumps(model, allow_nan=False)
    fr = result["frequency_response"]
    assert fr["hz"][-1] <= 30.0 and len(fr["hz"]) == len(fr["data_gain"]) == len(fr["model_phase_deg"])
    # Without a log the runner does not drain: the last cycle's queue is still there.
    (kind_trace, trace), (kind_model, message) = proc.messages()
    assert (kind_trace, kind_model) == ("trace", "model") and trace["record"] == "validation"
    assert message["theta"] == result["a"] + result["b"]
    assert proc.messages() == []  # drained once


def test_the_procedure_alone_recovers_a_known_arx_model_exactly():
    """No rig: records simulated by scipy from a known ARX(2,2,1) model, handed over as cycles."""
    profile = load_profile("mill")
    (dac, feedback), = profile.axes
    settings = IdentifySettings(register=7, na_values=(1, 2, 3), nk_values=(1, 2))
    proc = Identify(settings, dac, feedback, FS, list(profile.adcs), [dac.safe_code])
    a_true, b_true = np.array([-1.2, 0.5]), np.array([0.2, 0.1])
    column = [c.name for c in profile.adcs].index(feedback.name)
    for cycle in range(2):
        table = proc.plan_cycle(cycle).table
        u = dac.cal.to_value(table[:, 0])
        y = scipy.signal.lfilter(np.r_[0.0, b_true], np.r_[1.0, a_true], u)  # y(t) from u(t−1)…
        adc = np.zeros((len(u), len(profile.adcs)))
        # Row i of a cycle is the scan one interval after command i: y(i + 1), unrounded codes.
        adc[:, column] = feedback.cal.to_code(np.r_[y[1:], y[-1]])
        proc.finish_cycle(CycleData(cycle, table, table, adc, 0, 1 / FS))
    result = proc.result()
    assert result["order"] == [2, 2, 1]
    np.testing.assert_allclose(result["a"], a_true, atol=1e-9)
    np.testing.assert_allclose(result["b"], b_true, atol=1e-9)
    assert result["fit_pct"] == pytest.approx(100.0, abs=1e-6)
    kinds = [kind for kind, _ in proc.messages()]
    assert kinds == ["trace", "model"]


def test_200_um_saturates_the_servo_valve():
    _, result = run_identify(IdentifySettings(register=7, amplitude=200.0, saturation=("SERVOI", 50.0)))
    saturation = result["saturation_estimation"]
    assert saturation["saturated"] and saturation["monitor_peak"] == pytest.approx(50.0, abs=0.5)
    assert saturation["monitor_at_limit_pct"] > 20.0
    assert result["dc_gain"] > 1.5  # rate-limited: the linear model mistakes a slow ramp for gain


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_clock_study_is_judged_from_the_correlation_as_groves_judged_fig_3_4(seed):
    """30 Hz too slow, 300 Hz too fast, 100 Hz suitable, each sampled at twice its clock (Groves §3.4).

    The ARX fit would rank them otherwise (30 Hz fits best): only the correlation tells.
    """
    judged = {}
    for clock_hz in (30.0, 100.0, 300.0):
        interval_s = round(1e6 / (2 * clock_hz)) * 1e-6
        proc, result = run_identify(IdentifySettings(clock_hz=1 / interval_s / 2), interval_s, seed)
        assert proc.hold == pytest.approx(2.0)
        judged[clock_hz] = result
    slow, best, fast = judged[30.0]["clock"], judged[100.0]["clock"], judged[300.0]["clock"]
    assert [slow["verdict"], best["verdict"], fast["verdict"]] == ["too slow", "suitable", "too fast"]
    # Over within a few samples at 30 Hz; at 300 Hz a longer response but a noisy tail.
    assert slow["response_samples"] <= 4 < best["response_samples"] < fast["response_samples"]
    assert fast["tail_pct"] > 3 * best["tail_pct"]
    assert judged[30.0]["fit_pct"] > judged[100.0]["fit_pct"]
    assert judged[30.0]["advice"][-1] == slow["reason"] and "too slow" in slow["reason"]
    assert "too fast" in judged[300.0]["advice"][-1]
    assert best["reason"] not in judged[100.0]["advice"]


def test_clock_judgement_on_made_up_curves():
    """The judgement alone: length counted around the peak, both conditions needed for each verdict."""
    short = np.r_[0.2, 1.0, 0.5, 0.05, 0.2, 0.0]  # the 0.2 after the dip is noise, not response
    assert significant_length(short) == 3
    assert significant_length(np.zeros(5)) == 0
    assert judge_clock(short, 0.1, hold=2, clock_hz=30, highest_hz=30).verdict == "too slow"
    # As short, but a clock whose flat band covers the band of interest is not too slow.
    assert judge_clock(short, 0.1, hold=2, clock_hz=200, highest_hz=30).verdict == "suitable"
    long = np.exp(-np.arange(60) / 10.0)
    assert judge_clock(long, 3.0, hold=2, clock_hz=300, highest_hz=30).verdict == "too fast"
    assert judge_clock(long, None, hold=2, clock_hz=300, highest_hz=30).verdict == "too fast"
    assert judge_clock(long, 1.0, hold=2, clock_hz=300, highest_hz=30).verdict == "suitable"
    # A noisy tail at a clock near the band of interest is the amplitude's fault, not the clock's.
    assert judge_clock(long, 3.0, hold=2, clock_hz=100, highest_hz=30).verdict == "suitable"


def test_a_clock_that_does_not_divide_the_sample_rate_is_refused_or_shows_noisy_correlation():
    with pytest.raises(BadValue, match="integer multiple"):
        run_identify(IdentifySettings(register=7, clock_hz=90.0))
    _, result = run_identify(IdentifySettings(register=7, clock_hz=90.0, fractional_clock=True))
    # Bits of 2 or 3 samples: the input autocorrelation is no longer two-valued.
    assert result["autocorrelation_sidelobe_pct"] > 0.3
    assert result["hold"] == pytest.approx(200.0 / 90.0)


@pytest.mark.parametrize("change, match", [
    ({"register": 8}, "register length"),
    ({"register": 12}, "register length"),
    ({"clock_hz": 60.0}, "integer multiple"),
    ({"amplitude": 2.0}, "half a code"),
    ({"amplitude": 2500.0}, "limits"),
    ({"offset": 1990.0}, "limits"),
    ({"lags": 300}, "lags"),
    ({"saturation": ("NOSUCH", 50.0)}, "saturation channel"),
    ({"saturation": ("SERVOI", 0.0)}, "saturation limit"),
    ({"periods": 0}, "periods"),
    ({"criterion": "bic"}, "criterion"),
    ({"select": "best"}, "order selection"),
    ({"min_fit_pct": math.nan}, "min_fit_pct"),
])
def test_bad_settings_are_refused_naming_the_setting(change, match):
    profile = load_profile("mill")
    (dac, feedback), = profile.axes
    with pytest.raises(BadValue, match=match):
        Identify(IdentifySettings(**{"register": 7, **change}), dac, feedback, FS, list(profile.adcs), [2048])


@pytest.mark.parametrize("hold", [2.5, 0, -1, math.inf, True])
def test_a_hold_that_is_not_a_whole_number_of_samples_is_refused(hold):
    with pytest.raises(BadValue, match="hold"):
        clock_from_hold(hold, FS)


def test_cli_json_model_file_and_attachment(tmp_path, capsys):
    from logs.reader import RunReader

    out, model = tmp_path / "run.mcap", tmp_path / "model.json"
    code = main(["run", "identify", "--rig", "mill", "--register", "7", "--hold", "2", "--json", "--quiet",
                 "--out", str(out), "--save-model", str(model)])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["verdict"] == "ok" and report["clock_hz"] == 100.0
    assert {"order", "a", "b", "fit_pct"} <= set(report)
    saved = json.loads(model.read_text())
    assert saved["order"] == report["order"] and saved["a"] == report["a"]
    with RunReader(out) as log:
        assert [a.name for a in log.attachments] == ["mill.profile.toml", "model.json"]
        assert json.loads(log.attachment(log.attachments[1]).data)["b"] == report["b"]
        assert len(log.messages("/bench/trace")) == 2  # one record per cycle
        (model_message,) = log.messages("/bench/model")
        assert model_message["theta"] == report["a"] + report["b"]


@pytest.mark.parametrize("argv, match", [
    (["--register", "8"], "register length"),
    (["--hold", "2.5"], "hold"),
    (["--clock", "60"], "integer multiple"),
    (["--clock", "50", "--hold", "2"], "--clock with --hold"),
])
def test_cli_bad_input_exits_2_with_a_clear_message(argv, match, tmp_path, capsys):
    code = main(["run", "identify", "--rig", "mill", "--quiet", "--out", str(tmp_path / "x.mcap"), *argv])
    assert code == 2 and match in capsys.readouterr().err


@pytest.mark.parametrize("rig, argv, unit", [("mill", ["--amplitude", "2500"], "um"),
                                             ("robot", ["--amplitude", "25"], "rad")])
def test_a_test_outside_the_channel_is_refused_in_the_units_the_options_take(rig, argv, unit, tmp_path, capsys):
    # ±25 suits the mill's µm, not a robot axis's rad: say so in the options' own units.
    code = main(["run", "identify", "--rig", rig, "--quiet", "--out", str(tmp_path / "x.mcap"), *argv])
    err = capsys.readouterr().err
    assert code == 2 and f"± {argv[-1]} {unit}" in err and f"--amplitude in {unit}" in err
