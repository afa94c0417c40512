"""The real loop measured from r and y (bench.control.loop_check): figures of known loops."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from bench.control.loop_check import (design_loop, late_in_level, limit_cycle, measure_loop,
                                      natural_frequency_and_damping)
from bench.control.poleplace import desired_poles

FS = 200.0


def square(n: int, period: int, amplitude: float = 10.0) -> np.ndarray:
    return np.where((np.arange(n) // (period // 2)) % 2 == 0, amplitude, -amplitude)


def test_a_known_second_order_loop_measures_as_its_own_design():
    """r through the design's own transfer function: measured and designed figures agree."""
    r = square(800, 50)
    t = np.r_[1.0, desired_poles(200.0, 0.7, FS)]
    y = scipy.signal.lfilter(np.r_[0.0, t.sum()], t, r)
    measured = measure_loop(r, y, FS, start=100, period=50, guess=t[1:])
    designed = design_loop(r, 200.0, 0.7, FS, start=100, period=50)
    assert measured.overshoot_pct == pytest.approx(designed.overshoot_pct, abs=0.1)
    assert measured.steady_state_error_pct < 0.1
    wn, zeta = natural_frequency_and_damping(measured.poles, FS)
    assert wn == pytest.approx(200.0, rel=0.01) and zeta == pytest.approx(0.7, abs=0.01)


def relay_loop(gain: float, n: int = 600, limit: float = 5.0) -> np.ndarray:
    """The control of a proportional loop around an integrator with a lag, u clipped at ±limit."""
    y, v, u = 0.0, 0.0, np.zeros(n)
    for k in range(n):
        r = 1.0 if (k // 100) % 2 == 0 else -1.0
        u[k] = np.clip(gain * (r - y), -limit, limit)
        v += 0.5 * (u[k] - v)  # the actuator's lag
        y += 0.2 * v
    return u


def test_an_unstable_loop_held_by_its_limits_is_a_limit_cycle():
    """At a gain the lag makes unstable the control bangs between its limits; at a low gain it does not."""
    cycling, calm = limit_cycle(relay_loop(40.0), -5.0, 5.0), limit_cycle(relay_loop(1.0), -5.0, 5.0)
    assert cycling.holds() and cycling.share_pct > 50 and cycling.switches > 50
    assert not calm.holds() and calm.switches == 0


def test_saturating_on_a_step_or_staying_on_a_limit_is_no_limit_cycle():
    """A big step pins u at one limit while the loop catches up, or for good when the reference
    is beyond reach: it never swings between the limits while the reference holds."""
    r = square(400, 40)
    levels = late_in_level(r)
    assert levels[:10].tolist() == [-1] * 10 and levels[10:20].tolist() == [0] * 10 and levels[20] == -1
    catching_up = np.where(np.arange(400) % 20 < 5, np.sign(r) * 5.0, 0.5 * np.sign(r))
    pinned = np.sign(r) * 5.0
    for u in (catching_up, pinned):
        assert not limit_cycle(u, -5.0, 5.0, levels=levels).holds()
    assert limit_cycle(pinned, -5.0, 5.0, levels=levels).switches == 0


def test_a_limit_applied_as_the_nearest_code_counts_within_half_a_code():
    """An actuator applying whole codes of 4.88 units sets the limit 100 as 97.66."""
    u = np.tile([97.66, -97.66], 20)
    assert limit_cycle(u, -100.0, 100.0).share_pct == 0.0
    assert limit_cycle(u, -100.0, 100.0, within=0.5 * 4.88).holds()
