"""`sweep` through the runner on the embedded demo rig, whose channels are known linear plants."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bench.cli import main
from bench.control.freqresp import FactoredTF
from bench.procedures.sweep import Sweep, SweepSettings
from bench.runner import Runner
from bench.session import open_rig
from drivers.errors import BadValue

# virtual_rig/plants/demo.py: y0 = u0 / (1 + 0.05 s); y1 = u1 · ωn²/(s² + ωn s + ωn²), 5 Hz; noise 1 code.
DEMO = {0: FactoredTF(1.0, (0.05,)), 1: FactoredTF(1.0, (), ((2 * math.pi * 5.0, 0.5),))}
FREQS = (0.5, 1.0, 2.0, 3.5, 5.0, 7.0, 10.0, 15.0, 22.0)
SETTINGS = {0: SweepSettings(FREQS, 200.0, orders=(1, 0, 0, 0)), 1: SweepSettings(FREQS, 200.0, orders=(0, 1, 0, 0))}


def _sweep(axis: int) -> Sweep:
    with open_rig("demo") as rig:
        dt = rig.iface.interval_s
        proc = Sweep(["u0", "u1"], [axis], [2048, 2048], [2048, 2048], dt, [(0, 4095)] * 2, SETTINGS[axis])
        result = Runner(rig, proc).run()
    assert result["verdict"] == "ok" and result["cycles"] == len(FREQS)
    return proc


@pytest.mark.parametrize("axis", [0, 1])
def test_sweep_measures_the_known_plant_and_fits_it(axis):
    proc = _sweep(axis)
    points = proc.points[axis]
    exact = DEMO[axis].response([p.frequency_hz for p in points], proc.interval_s)  # the ZOH plant
    for p, h in zip(points, exact):
        # 95 % intervals, plus a little for the ADC's rounding (not in the white-noise model)
        assert abs(p.gain - abs(h)) <= 2 * p.gain_ci + 0.002
        assert abs(np.angle(p.response / h)) <= 2 * p.phase_ci_rad + 0.002
    tf = proc.fits[axis].tf
    assert tf.gain == pytest.approx(1.0, abs=0.005)
    if axis == 0:
        assert tf.real_poles[0] == pytest.approx(0.05, rel=0.02)
    else:
        (wn, zeta), = tf.complex_poles
        assert wn / (2 * math.pi) == pytest.approx(5.0, rel=0.01) and zeta == pytest.approx(0.5, rel=0.02)
        assert proc.result()["natural_frequency_hz"]["u1"] == pytest.approx(5.0, rel=0.01)
    assert proc.fits[axis].peak_gain_error_sq < 0.01  # dB²
    assert proc.output().data[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_sweep_reports_factors_and_gain_error(tmp_path, capsys):
    bode = tmp_path / "bode.png"
    code = main(["run", "sweep", "--rig", "demo", "--axis", "u1", "--freqs", "1,4,5,6,12", "--amplitude", "200",
                 "--fit", "0,1,0,0", "--bode", str(bode), "--json", "--quiet", "--out", str(tmp_path / "s.mcap")])
    report = json.loads(capsys.readouterr().out)
    assert code == 0 and report["verdict"] == "ok" and bode.read_bytes()[:4] == b"\x89PNG"
    assert report["factors"]["u1"]["complex_poles"][0]["wn_hz"] == pytest.approx(5.0, rel=0.02)
    assert report["gain_error"]["u1"] < 0.1  # peak |gain error|, dB


def test_sweep_refuses_bad_input(tmp_path, capsys):
    with pytest.raises(BadValue, match="Nyquist"):
        Sweep(["u0"], [0], [2048], [2048], 0.01, [(0, 4095)], SweepSettings((1.0, 60.0)))
    with pytest.raises(BadValue, match="inside the channel"):
        Sweep(["u0"], [0], [4050], [2048], 0.01, [(0, 4095)], SweepSettings(amplitude=100.0))
    assert main(["run", "sweep", "--rig", "demo", "--axis", "nope", "--quiet", "--out", str(tmp_path / "s.mcap")]) == 2
    assert "--axis" in capsys.readouterr().err


def test_identify_method_sine_sweep_runs_the_sweep(tmp_path, capsys):
    code = main(["run", "identify", "--method", "sine-sweep", "--rig", "demo", "--points", "4", "--json", "--quiet",
                 "--out", str(tmp_path / "s.mcap")])
    out, err = capsys.readouterr()
    assert code in (0, 1), err
    assert json.loads(out)["procedure"] == "sweep"
