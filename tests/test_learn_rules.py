"""The pure update rules of `learn` (SPEC §7.1), fed synthetic errors: no bus, no rig."""

from __future__ import annotations

import numpy as np
import pytest

from bench.procedures.base import CycleData
from bench.procedures.learn import Learn, LearnSettings, TrackingEnvelopeExceeded
from bench.procedures.learning import (
    first_out_of_bounds,
    lead_error,
    lead_valid,
    learning_change,
    next_datum,
    repeatability_bounds,
)
from bench.procedures.tablefile import format_table, parse_table
from bench.procedures.window import window, window_table
from drivers.errors import BadValue

FLAT = window_table(0.0)  # a window of 1 everywhere: isolates the other rules


# --- window ------------------------------------------------------------------------------------

def test_window_is_one_at_the_datum_zero_before_and_decays_exponentially_to_the_segment_end():
    w = window(101, 20, window_table(3.0, points=9))
    assert np.all(w[:20] == 0) and w[20] == 1.0
    assert np.all(np.diff(w[20:]) < 0)
    exact = np.exp(-3.0 * np.arange(81) / 80)
    # A 9-node table with linear interpolation: within 2 % of the exponential everywhere,
    # exact at the nodes.
    assert np.max(np.abs(w[20:] - exact)) < 0.02
    assert w[20::10] == pytest.approx(exact[::10], abs=1e-12)
    assert w[-1] == pytest.approx(np.exp(-3.0))


def test_window_taper_rounds_changes_below_half_a_code_to_zero_at_the_tail():
    n = 200
    error = np.full((n, 1), 6.0)
    change = learning_change(error, 0, n, 0, np.array([0.9]), window_table(3.0))[:, 0]
    # 0.9·6·w < 0.5 where w < 0.0926, i.e. x > ln(10.8)/3 = 0.793: the tail is exactly 0,
    # so the tuned command blends into the untuned one after the segment.
    x = np.arange(n) / (n - 1)
    assert change[0] == 5
    assert np.all(change[x > 0.80] == 0) and np.all(change[x < 0.78] >= 1)
    assert np.all(np.diff(change) <= 0)


def test_window_rejects_bad_tables_and_datums():
    with pytest.raises(BadValue, match="decay"):
        window_table(-1.0)
    with pytest.raises(BadValue, match="points"):
        window_table(3.0, points=1)
    with pytest.raises(BadValue, match="datum"):
        window(10, 10, FLAT)


# --- lead, bounds, datum -----------------------------------------------------------------------

def test_phase_lead_corrects_sample_i_from_the_error_p_intervals_after_it_was_latched():
    # Response row i is read one interval after command row i was latched, so Vernon's
    # e[i + p] is row i + p − 1, and his p = 1 (eq. 6.15) is the row itself.
    error = np.arange(10.0)[:, None] * np.array([1.0, -1.0])
    led = lead_error(error, 5)
    assert led[:6, 0].tolist() == [4, 5, 6, 7, 8, 9] and led[6:, 0].tolist() == [9] * 4
    assert np.array_equal(lead_error(error, 1), error)
    change = learning_change(led, 0, 10, 0, np.array([1.0, 1.0]), FLAT)
    assert change[0].tolist() == [4, -4] and change[4].tolist() == [8, -8]
    with pytest.raises(BadValue, match="lead"):
        lead_error(error, 0)


def test_bounds_are_per_axis_and_the_datum_is_the_first_sample_with_any_axis_outside():
    bounds = np.array([2.0, 3.0, 4.0])
    error = np.zeros((50, 3))
    error[10] = [2, 3, 4]     # on the bounds: inside
    error[20] = [0, 0, -4.5]  # axis 3 outside
    error[30] = [2.5, 0, 0]   # axis 1 outside
    assert first_out_of_bounds(error, bounds, 0, 50) == 20
    assert first_out_of_bounds(error, bounds, 21, 50) == 30
    assert first_out_of_bounds(error, bounds, 31, 50) == 50  # fully tuned: the segment end


def test_datum_advances_never_goes_back_and_obeys_the_cycles_per_datum_limit():
    bounds = np.array([3.0])
    error = np.zeros((40, 1))
    error[[5, 12, 13]] = 10.0
    d = next_datum(error, bounds, 0, 40, None, 0, max_tries=3)
    assert d == 5
    assert next_datum(error, bounds, 0, 40, 5, 2, max_tries=3) == 5   # tries left at this datum
    assert next_datum(error, bounds, 0, 40, 5, 3, max_tries=3) == 12  # limit reached: skip it
    error[5] = 0.0
    assert next_datum(error, bounds, 0, 40, 5, 1, max_tries=3) == 12  # tuned: index on
    error[2] = 10.0  # a sample behind the datum going out again does not pull it back
    assert next_datum(error, bounds, 0, 40, 12, 1, max_tries=3) == 12
    error[12:14] = 0.0
    assert next_datum(error, bounds, 0, 40, 12, 1, max_tries=3) == 40


def test_only_the_segment_from_the_datum_changes_with_gain_per_axis():
    error = np.full((100, 2), 10.0)
    change = learning_change(error, 30, 70, 40, np.array([0.5, 0.9]), FLAT)
    assert np.all(change[:40] == 0) and np.all(change[70:] == 0)
    assert np.all(change[40:70] == [5, 9])


def test_rows_without_valid_data_keep_their_correction_and_do_not_feed_the_filter():
    error = np.full((40, 1), 10.0)
    error[10:14] = 900.0  # what a slipped scan would have read: never learnt from
    valid = np.ones(40, dtype=bool)
    valid[10:14] = False
    change = learning_change(error, 0, 40, 0, np.array([1.0]), FLAT, valid=valid)[:, 0]
    assert np.all(change[10:14] == 0) and np.all(change[:10] == 10) and np.all(change[14:] == 10)
    filtered = learning_change(error, 0, 40, 0, np.array([1.0]), FLAT, filter_pole=0.5, valid=valid)[:, 0]
    assert np.all(filtered[10:14] == 0) and filtered[14:].max() <= 10  # the 900s never reach the filter
    # Lead 5: command row i learns from response row i + 4, so rows 6..9 lose their error.
    assert np.flatnonzero(~lead_valid(valid, 5)).tolist() == [6, 7, 8, 9]


def test_single_pole_filter_smooths_the_change_and_lags_a_step():
    error = np.zeros((60, 1))
    error[20:] = 10.0
    raw = learning_change(error, 0, 60, 0, np.array([1.0]), FLAT)[:, 0]
    filtered = learning_change(error, 0, 60, 0, np.array([1.0]), FLAT, filter_pole=0.5)[:, 0]
    assert raw[20] == 10
    # y[i] = 0.5·y[i−1] + 0.5·x[i]: 5, 7.5, 8.75, … towards 10
    assert filtered[19] == 0 and filtered[20] == 5 and filtered[21] == 8 and filtered[-1] == 10
    spike = np.zeros((60, 1))
    spike[30] = 20.0
    assert learning_change(spike, 0, 60, 0, np.array([1.0]), FLAT, filter_pole=0.8).max() < 20 * 0.25
    with pytest.raises(BadValue, match="filter pole"):
        learning_change(error, 0, 60, 0, np.array([1.0]), FLAT, filter_pole=1.0)


def test_automatic_bounds_follow_the_scatter_of_repeated_responses():
    rng = np.random.default_rng(3)
    base = np.linspace(1000, 2000, 300)[:, None] * np.ones(3)
    responses = base + rng.normal(0.0, [0.3, 1.1, 2.1], size=(6, 300, 3)) + np.array([5, -7, 9])
    bounds = repeatability_bounds(responses, sigma=2.5)
    # Offsets repeat (tuning removes them); only the scatter sets the bound: ceil(2.5·σ).
    assert bounds.tolist() == [1, 3, 6]
    assert repeatability_bounds(np.repeat(base[None], 3, axis=0)).tolist() == [1, 1, 1]  # floor
    with pytest.raises(BadValue, match="repeatability"):
        repeatability_bounds(base[None])


# --- the Learn procedure, fed synthetic responses ------------------------------------------------

def cycle(k: int, command: np.ndarray, response: np.ndarray) -> CycleData:
    return CycleData(k, command, response, response, 0, 0.01)


def lagging_plant(command: np.ndarray, lag: int = 2, gain: float = 0.8) -> np.ndarray:
    """A response that is a delayed, attenuated copy of the command about its first row."""
    delayed = np.concatenate([np.repeat(command[:1], lag, axis=0), command[:-lag]])
    return np.rint(command[0] + gain * (delayed - command[0])).astype(np.int64)


def ramp_table(n: int = 120, axes: int = 3) -> np.ndarray:
    s = np.clip((np.arange(n) - 20) / 60, 0, 1)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    return np.rint(1500 + np.outer(shape, 300 + 100 * np.arange(axes))).astype(np.int64)


def run_synthetic(proc: Learn, plant, cycles: int = 60) -> list[dict]:
    out = []
    for k in range(cycles):
        if proc.done:
            break
        command = proc.plan_cycle(k).table
        out.append(proc.finish_cycle(cycle(k, command, plant(command))))
    return out


def test_learn_tunes_a_lagging_plant_leaving_untuned_rows_untouched():
    reference = ramp_table()
    proc = Learn(reference, [(20, 90)], LearnSettings(lead=3, bounds=(2, 3, 4)))
    summaries = run_synthetic(proc, lagging_plant)
    assert proc.result()["verdict"] == "tuned" and summaries[-1]["verdict"] == "tuned"
    assert proc.result()["cycles_to_tune"] == len(summaries) - 1
    peaks = np.array([s["peak_error"] for s in summaries])
    assert np.all(peaks[-1] < peaks[0] / 5)
    changed = np.flatnonzero(np.any(proc.tuned_table != reference, axis=1))
    assert changed.min() >= 20 and changed.max() < 90  # only the tuned segment
    datums = [s["datum"] for s in summaries]
    assert datums == sorted(datums)
    # tuned on the whole window of the final cycle, the rows behind the datum included
    assert np.all(np.array(summaries[-1]["peak_error_tuned_window"]) <= [2, 3, 4])


def test_learn_diverges_safely_and_keeps_the_best_table():
    reference = ramp_table()
    # A plant that answers with the opposite sign: every update makes things worse.
    proc = Learn(reference, [(20, 90)], LearnSettings(lead=1, divergence=1.5))
    summaries = run_synthetic(proc, lambda c: reference + 5 - 2 * (c - reference))
    assert proc.verdict == "diverged" and summaries[-1]["verdict"] == "diverged"
    assert np.array_equal(proc.tuned_table, reference)  # the untuned table was the best


def test_learn_that_helps_then_grows_an_oscillation_stops_near_its_best():
    reference = ramp_table()
    proc = Learn(reference, [(20, 90)], LearnSettings(lead=1, divergence=2.0, bounds=(2, 3, 4)))
    played = []
    for k, peak in enumerate((50, 10, 30)):  # 30 > 2·10 + 4 on every axis: diverged
        played.append(proc.plan_cycle(k).table.copy())
        response = reference.copy()
        response[60] -= peak
        summary = proc.finish_cycle(cycle(k, played[-1], response))
    assert summary["verdict"] == "diverged" and proc.result()["verdict"] == "diverged"
    assert np.array_equal(proc.tuned_table, played[1])  # the command of the best cycle


def test_learn_stops_on_the_envelope_with_a_message_naming_axis_and_sample():
    reference = ramp_table()
    proc = Learn(reference, [(20, 90)], LearnSettings(envelope=(500, 50, 500)))
    response = reference.copy()
    response[60, 1] += 80
    with pytest.raises(TrackingEnvelopeExceeded, match="axis 1 at sample 60"):
        proc.finish_cycle(cycle(0, reference, response))


def test_learn_measures_automatic_bounds_before_learning():
    reference = ramp_table()
    rng = np.random.default_rng(0)
    proc = Learn(reference, [(20, 90)], LearnSettings(repeat_cycles=3, bounds=None, lead=3))
    noisy = lambda c: lagging_plant(c) + rng.integers(-1, 2, size=c.shape)  # noqa: E731
    summaries = run_synthetic(proc, noisy, cycles=3)
    assert [s["verdict"] for s in summaries[:2]] == ["measure", "measure"]
    assert np.array_equal(proc.plan_cycle(1).table, reference) or summaries[2].get("bounds")
    assert summaries[2]["bounds"] == proc.result()["bounds"] and all(1 <= b <= 3 for b in summaries[2]["bounds"])
    assert proc.updates == 1  # the last measuring cycle is also the first learning cycle


@pytest.mark.parametrize("settings, match", [
    (LearnSettings(gain=1.5), "gain"), (LearnSettings(gain=(0.9, 0.9)), "gain"),
    (LearnSettings(bounds=(2, 3)), "bounds"), (LearnSettings(lead=0), "lead"),
    (LearnSettings(repeat_cycles=1), "repeatability"), (LearnSettings(divergence=1.0), "divergence"),
    (LearnSettings(filter_pole=1.2), "filter"), (LearnSettings(bounds=None), "bounds"),
])
def test_learn_rejects_bad_settings_by_name(settings, match):
    with pytest.raises(BadValue, match=match):
        Learn(ramp_table(), [(20, 90)], settings)


def test_learn_rejects_segments_outside_the_table():
    with pytest.raises(BadValue, match="tuned segments"):
        Learn(ramp_table(), [(100, 130)])


def test_table_file_round_trips_and_rejects_garbage():
    table = ramp_table(30)
    text = format_table(table, ("swing", "vertical", "horizontal"), {"motion": "vernon-6.14"})
    assert text.startswith("# hil-bench command table\n# axes: swing,vertical,horizontal\n# motion: vernon-6.14\n")
    assert np.array_equal(parse_table(text), table)
    with pytest.raises(BadValue, match="my.csv"):
        parse_table("1,2\n3,x\n", "my.csv")
    with pytest.raises(BadValue, match="non-integer"):
        parse_table("1.5,2\n")


def test_bench_per_cycle_update_of_a_650_sample_3_axis_table(benchmark):
    """SPEC target: the per-cycle update of a 3-axis 650-sample table well under 5 ms."""
    reference = ramp_table(650)
    rng = np.random.default_rng(1)
    response = reference + rng.integers(-20, 21, size=reference.shape)
    data = cycle(0, reference, response)

    def one_update():
        proc = Learn(reference, [(100, 300)])
        return proc.finish_cycle(data)

    summary = benchmark(one_update)
    assert summary["datum"] >= 100
