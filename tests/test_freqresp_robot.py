"""`sweep` on the hydraulic robot rig: each axis's closed-loop natural frequency (SPEC §5.1 R1)."""

from __future__ import annotations

from bench.procedures.sweep import Sweep, SweepSettings
from bench.runner import Runner
from bench.session import open_rig

# Eight frequencies around the resonances, centred between table 6.14's low and high codes.
SETTINGS = SweepSettings((1.0, 3.0, 6.0, 9.0, 11.0, 13.0, 16.0, 20.0), 50.0)
HOLD = [1797, 2047, 2213]


def test_sweep_measures_each_robot_axis_natural_frequency():
    with open_rig("robot") as rig:
        names = [dac.name for dac, _ in rig.profile.axes]
        start = [float(rig.first_scan.codes[i]) for i in range(3)]
        proc = Sweep(names, [0, 1, 2], HOLD, start, rig.iface.interval_s,
                     [(dac.min_code, dac.max_code) for dac, _ in rig.profile.axes], SETTINGS)
        result = Runner(rig, proc).run()
    # The factored fit (one real pole, one quadratic) follows swing and vertical within the
    # sweep's 3 dB, but misses the horizontal's measured gain by 16 dB: the verdict says so.
    gain_error = result["gain_error"]
    assert gain_error["swing"] < 3 and gain_error["vertical"] < 3 and gain_error["horizontal"] > 3
    assert result["verdict"] == "poor-fit" and result["verdict_reason"].startswith("horizontal")
    wn = result["natural_frequency_hz"]
    assert all(8.0 <= wn[a] <= 16.0 for a in names), wn  # R1: 8–16 Hz depending on configuration
    assert abs(wn["vertical"] - 13.0) < 1.5  # axis 2's own mode ~13 Hz
    for a in names:
        low = result["axes"][a]["points"][0]
        assert abs(low["gain"] - 1.0) < 0.1  # a position loop: unity gain at 1 Hz
