"""The self-tuning controller in closed loop with a simulated linear mill position loop (Groves §4, App. B8).

The plant is SPEC §5.2's position loop (Groves App. B1, five states), ZOH-discretised by scipy
at 200 Hz and stepped in numpy here; the reference is the ±10 µm, 4 Hz square wave of
SPEC §7.3. The oracle for the designed response is scipy's filter of the true plant's B with
the desired T: the pole-placement loop gives ``y = [T/B]_{z=1} z⁻¹B/T r`` exactly when the
estimate is exact. With the plant's sampling zeros in B that response overshoots 4.0 %; the
continuous second-order prototype (ωn = 200 rad/s, ζ = 0.7) overshoots 4.6 %.
"""

import json
import math

import numpy as np
import pytest
import scipy.signal

from bench.control import (Event, PerformanceMonitor, SelfTuner, SelfTunerConfig, desired_poles, reference_waveform,
                           step_figures)
from drivers.errors import BadValue

FS = 200.0


def _mill(kmill=4.5e8):
    kgap, bulk, area, dd, m = 25.0, 1.4e9, 0.58, 5e6, 1e5
    v, wn, damp = 0.04 * area, 2 * np.pi * 60, 1.1
    forward = np.array([kgap * wn**2 * bulk * area])
    open_den = np.polymul(np.polymul([1, 2 * damp * wn, wn**2], [1, 0]), [v * m, dd * v, v * kmill + bulk * area**2])
    ss = scipy.signal.tf2ss(forward, np.polyadd(open_den, forward))
    A, B, C, _, _ = scipy.signal.cont2discrete(ss, 1 / FS, method="zoh")
    num, den = scipy.signal.ss2tf(A, B, C, np.zeros((1, 1)))
    return (A, B[:, 0], C[0]), num[0][1:], den[1:]  # plant, b (delay 1), a


def _square(samples):
    return reference_waveform("square", samples, fs=FS, amplitude=10.0, hz=4.0)  # ±10 µm, 4 Hz


def _run(tuner, r, plants, noise=0.0, seed=0, change_at=None, actuator=None):
    """Close the loop; ``actuator`` is what the plant makes of the tuner's u (None: u itself)."""
    rng = np.random.default_rng(seed)
    (A, B, C), x = plants[0], np.zeros(plants[0][0].shape[0])
    ys, us, ticks = [], [], []
    for k, rk in enumerate(r):
        if change_at is not None and k == change_at:
            A, B, C = plants[1]
        y = float(C @ x) + noise * rng.normal()
        tick = tuner.step(float(rk), y)
        x = A @ x + B * (tick.u if actuator is None else actuator(tick.u))
        ys.append(y), us.append(tick.u), ticks.append(tick)
    return np.array(ys), np.array(us), ticks


def _designed(b, r):
    t = desired_poles(200.0, 0.7, FS)
    return scipy.signal.lfilter(np.r_[0, b] * (1 + t.sum()) / b.sum(), np.r_[1, t], r)


def _overshoots(y, r, start):
    """Overshoot (%) of each 20 µm step of the square wave after sample `start`."""
    return step_figures(r, y, start=start).overshoot_pct


def test_square_wave_is_followed_with_the_designed_response():
    plant, b_true, a_true = _mill()
    r = _square(800)
    tuner = SelfTuner()  # Groves's settings: ARX(5,5), switch on after 100 samples
    y, u, ticks = _run(tuner, r, [plant])
    assert tuner.switch_on_tick == 99  # 0.5 s at 200 Hz
    assert not ticks[98].closed_loop and ticks[99].closed_loop and Event.SWITCH_ON in ticks[99].events
    # Open loop before switch-on: the control is the reference.
    np.testing.assert_array_equal(u[:99], r[:99])
    # Within 0.1 % of the 20 µm step: what is left is the p0 = 1e4 prior in the one direction
    # the closed loop hardly excites (the control law itself is a linear relation in φ).
    late = slice(400, None)
    np.testing.assert_allclose(y[late], _designed(b_true, r)[late], atol=0.02)
    overshoots = _overshoots(y, r, start=400)
    theoretical = 100 * math.exp(-math.pi * 0.7 / math.sqrt(1 - 0.7**2))
    assert theoretical == pytest.approx(4.6, abs=0.01)
    designed = _overshoots(_designed(b_true, r), r, start=400)
    np.testing.assert_allclose(designed, 3.975, atol=0.001)
    np.testing.assert_allclose(overshoots, designed, atol=0.01)
    # No steady-state error: the last sample of every half period sits on the reference.
    ends = np.arange(424, 800, 25)
    np.testing.assert_allclose(y[ends], r[ends], atol=1e-5)
    assert np.max(np.abs(step_figures(r, y, start=400).steady_state_error)) < 1e-4
    # The estimate with its controller puts the dominant closed-loop poles at the design.
    dominant = np.sort_complex(tuner.closed_loop_poles()[:2])
    np.testing.assert_allclose(dominant, np.sort_complex(np.roots(np.r_[1, desired_poles(200, 0.7, FS)])), atol=1e-6)
    record = ticks[-1].as_record()
    assert record["tick"] == 799 and len(record["theta"]) == 10 and len(record["g"]) == 5
    assert json.loads(json.dumps(record, allow_nan=False)) == record
    np.testing.assert_allclose(ticks[-1].theta, np.r_[a_true, b_true], atol=2e-3)


def test_extra_delay_is_handled_as_leading_zeros_of_B():
    (A, B, C), b_true, _ = _mill()
    # One more sample of transport delay: an extra state holding the previous control.
    n = A.shape[0]
    A2 = np.block([[A, B[:, None]], [np.zeros((1, n + 1))]])
    B2 = np.r_[np.zeros(n), 1.0]
    C2 = np.r_[C, 0.0]
    r = _square(800)
    y, _, ticks = _run(SelfTuner(SelfTunerConfig(nk=2)), r, [(A2, B2, C2)])
    assert ticks[-1].closed_loop
    designed = _designed(np.r_[0.0, b_true], r)  # z⁻²B = z⁻¹·(z⁻¹B)
    np.testing.assert_allclose(y[400:], designed[400:], atol=0.02)


def test_usable_model_within_100_samples_with_measurement_noise():
    plant, b_true, _ = _mill()
    r = _square(800)
    y, _, ticks = _run(SelfTuner(), r, [plant], noise=0.05)
    assert all(np.all(np.isfinite(t.theta)) for t in ticks)
    overshoots = _overshoots(y, r, start=200)
    # Transducer noise biases an ARX estimate a little and puts scatter on each peak.
    assert abs(np.mean(overshoots) - 3.975) < 0.75 and np.max(overshoots) < 5.5
    ends = np.arange(224, 800, 25)
    # No steady-state error: the settled level, averaged over the half periods, is unbiased.
    settled = np.array([y[k - 5 : k + 1].mean() for k in ends])
    assert abs(np.mean(np.sign(r[ends]) * (settled - r[ends]))) < 0.05  # µm; noise 0.05 µm rms


def test_the_estimator_regresses_on_the_control_as_the_actuator_applied_it():
    """A 12-bit DAC rounds u to 4.9 µm codes: told so, the tuner's regressor is exact and the
    noise-free loop identifies the plant; not told, half a code of input error biases B."""
    quantum = 1e4 / 2048
    dac = lambda u: quantum * round(u / quantum)  # noqa: E731 - the actuator under test
    plant, b_true, a_true = _mill()
    r = _square(800)
    told = SelfTuner(actuator=dac)
    _, u, _ = _run(told, r, [plant])
    blind = SelfTuner()
    _run(blind, r, [plant], actuator=dac)
    np.testing.assert_allclose(u / quantum, np.round(u / quantum), atol=1e-9)  # what the tuner says it applied
    truth = np.r_[a_true, b_true]
    told_error = np.linalg.norm(told.rls.theta - truth)
    blind_error = np.linalg.norm(blind.rls.theta - truth)
    # Told: as exact as without a DAC at all (what is left is the p0 prior); not told: ‖Δθ‖ ≈ 0.74.
    assert told_error < 2e-3 and blind_error > 0.5


def test_the_monitor_judges_what_a_refit_would_explain_not_the_noise_level():
    rng = np.random.default_rng(11)
    n, window = 10, 200
    phis, noise = rng.normal(size=(1000, n)), rng.normal(size=1000)
    offset = rng.normal(size=n)
    offset /= np.linalg.norm(offset)  # a model error as large as the noise (φ has unit variance)
    shares = {}
    for level in (1e-3, 1e3):
        for name, delta in (("right", np.zeros(n)), ("wrong", offset * level)):
            monitor = PerformanceMonitor(n, window)
            for k, (phi, e) in enumerate(zip(phis, noise * level)):
                monitor.add(phi, phi @ delta + e)
                assert monitor.ready == (k + 1 >= window)
            shares[name, level] = monitor.explained_share()
        assert shares["right", level] < 0.06  # n / (2·window) = 0.025 for white noise
        assert 0.4 < shares["wrong", level] < 0.65  # half the error is the model's
    # Dimensionless: a thousand times the noise, the same share.
    assert shares["right", 1e3] == pytest.approx(shares["right", 1e-3], rel=1e-9)
    assert monitor.rms_error == pytest.approx(1e3 * np.sqrt(2), rel=0.2)


def test_plant_change_is_detected_and_retuned():
    plant, _, _ = _mill()
    stiff_plant, stiff_b, _ = _mill(kmill=9e8)
    r = _square(1000)
    config = SelfTunerConfig(converge_tol=1e-3, error_floor=1e-3)
    tuner = SelfTuner(config)
    y, _, ticks = _run(tuner, r, [plant, stiff_plant], change_at=500)
    events = [(k, e) for k, t in enumerate(ticks) for e in t.events]
    assert (99, Event.SWITCH_ON) in events
    assert any(e is Event.FREEZE and k < 500 for k, e in events)
    restart = [k for k, e in events if e is Event.RESTART]
    assert restart and 500 <= restart[0] < 520
    (record,) = tuner.restarts
    assert record.tick == restart[0] and record.explained_share > config.restart_share
    assert record.rms_error > config.error_floor and ticks[restart[0]].degradation == record.explained_share
    # The restart keeps θ and scales the covariance up, rather than forgetting what was learnt.
    k = restart[0]
    np.testing.assert_array_equal(ticks[k].theta, ticks[k - 1].theta)
    assert ticks[k].p_trace == pytest.approx(config.restart_inflation * ticks[k - 1].p_trace, rel=1e-9)
    assert any(e is Event.FREEZE and k > restart[0] for k, e in events)
    assert all(ticks[k].frozen for k in range(900, 1000))
    # The estimate frozen at convergence is a little less exact than a free-running one.
    late = slice(800, None)
    np.testing.assert_allclose(y[late], _designed(stiff_b, r)[late], atol=0.05)
    np.testing.assert_allclose(_overshoots(y, r, 800), _overshoots(_designed(stiff_b, r), r, 800), atol=0.1)


def test_restart_can_reset_the_covariance_instead():
    plant, _, _ = _mill()
    config = SelfTunerConfig(converge_tol=1e-3, error_floor=1e-3, restart_inflation=None)
    tuner = SelfTuner(config)
    _, _, ticks = _run(tuner, _square(700), [plant, _mill(kmill=9e8)[0]], change_at=500)
    (k,) = [t.tick for t in ticks if Event.RESTART in t.events]
    np.testing.assert_allclose(tuner.rls.P if k == 699 else ticks[k].p_trace, 10 * config.p0)


def test_no_restart_without_a_plant_change_in_noise():
    """Measurement noise makes the prediction error large but not explainable: the monitor stays quiet."""
    plant, _, _ = _mill()
    tuner = SelfTuner(SelfTunerConfig(converge_tol=1e-2))
    _, _, ticks = _run(tuner, _square(3000), [plant], noise=0.5, seed=4)
    events = [e for t in ticks for e in t.events]
    assert events.count(Event.CONVERGED) == 1 and Event.RESTART not in events
    shares = [t.degradation for t in ticks if t.degradation is not None]
    assert len(shares) > 2000 and max(shares) < 0.2  # restart_share is 0.3


def test_frozen_estimator_does_not_move():
    plant, _, _ = _mill()
    _, _, ticks = _run(SelfTuner(SelfTunerConfig(converge_tol=1e-3, error_floor=1e-3)), _square(400), [plant])
    frozen = [t for t in ticks if t.frozen]
    assert len(frozen) > 100
    np.testing.assert_array_equal(frozen[0].theta, frozen[-1].theta)


def test_control_limit_and_rate_are_enforced_and_reported():
    plant, _, _ = _mill()
    config = SelfTunerConfig(u_min=-12.0, u_max=12.0, du_max=8.0)
    _, u, ticks = _run(SelfTuner(config), _square(400), [plant])
    assert u.max() <= 12.0 and u.min() >= -12.0
    assert np.max(np.abs(np.diff(u))) <= 8.0 + 1e-12
    events = {e for t in ticks for e in t.events}
    assert {Event.LIMIT, Event.RATE} <= events


def test_a_diverging_estimate_is_discarded():
    plant, _, _ = _mill()
    tuner = SelfTuner(SelfTunerConfig(theta_limit=50.0))
    r = _square(200)
    _run(tuner, r[:150], [plant])
    theta_before = tuner.rls.theta.copy()
    tick = tuner.step(r[150], 1e9)  # a wild sample, e.g. a transducer spike
    assert Event.DISCARD in tick.events
    np.testing.assert_array_equal(tick.theta, theta_before)
    assert math.isfinite(tick.u)


def test_jump_in_the_output_resets_the_covariance():
    plant, _, _ = _mill()
    tuner = SelfTuner(SelfTunerConfig(jump_threshold=50.0))
    _, _, ticks = _run(tuner, _square(150), [plant])
    assert not any(Event.JUMP_RESET in t.events for t in ticks)
    trace_before = ticks[-1].p_trace
    tick = tuner.step(10.0, 500.0)
    assert Event.JUMP_RESET in tick.events
    assert tick.p_trace > 0.5 * 10 * tuner.config.p0 > 10 * trace_before


def test_without_excitation_the_controller_stays_off_and_nothing_is_nan():
    plant, _, _ = _mill()
    _, u, ticks = _run(SelfTuner(), np.zeros(150), [plant])
    assert not any(t.closed_loop for t in ticks)
    assert Event.SYNTHESIS_FAILED in ticks[120].events
    np.testing.assert_array_equal(u, 0.0)


@pytest.mark.parametrize("kwargs", [dict(nk=0), dict(na=0), dict(settle_samples=None), dict(u_min=1.0, u_max=1.0),
                                    dict(wn=0.0), dict(lam=1.5), dict(converge_tol=-1.0), dict(error_floor=-1.0),
                                    dict(monitor_window=1), dict(restart_share=0.0), dict(restart_share=1.0),
                                    dict(restart_inflation=0.5)])
def test_bad_configuration(kwargs):
    with pytest.raises(BadValue):
        SelfTuner(SelfTunerConfig(**kwargs))


def test_non_finite_sample_is_refused():
    with pytest.raises(BadValue, match="finite"):
        SelfTuner().step(1.0, float("nan"))


def test_bench_self_tuner_closed_loop_tick(benchmark):
    plant, _, _ = _mill()
    tuner = SelfTuner()
    r = _square(400)
    _run(tuner, r[:300], [plant])
    tick = benchmark(tuner.step, 10.0, 10.0)
    assert tick.closed_loop and not tick.frozen


def test_bench_self_tuner_frozen_monitored_tick(benchmark):
    """A tick once converged: the frozen controller plus the performance monitor's update and share."""
    plant, _, _ = _mill()
    # The error floor keeps the benchmark's repeated sample from restarting: the share is still judged.
    tuner = SelfTuner(SelfTunerConfig(converge_tol=1e-3, error_floor=1e6))
    _run(tuner, _square(600), [plant])
    assert tuner.frozen and tuner.monitor is not None and tuner.monitor.ready
    tick = benchmark(tuner.step, 10.0, 10.0)
    assert tick.frozen and tick.degradation is not None
