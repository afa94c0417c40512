"""`selftune` on the mill rig through the runner's closed-loop path (Groves §4.3, SPEC §7.3).

The rig is the default mill profile: transducer noise, capsule friction, eccentricity and strip
disturbances on, the reference quantised to 4.9 µm per DAC code and the position read at 2.4 µm
per ADC code. The reference is Groves's ±10 µm, 4 Hz square wave. The design oracle is the
continuous prototype (ωn = 200 rad/s, ζ = 0.7: 4.6 % overshoot) and its discrete response with
the plant's sampling zeros, 3.975 % (`tests/test_control_selftuner.py`).

A plant change mid-run is a ``plant-change`` fault; run as a script this module prints the
multi-seed table of docs/mill-experiments.md (``python tests/test_selftune_mill.py [--full]``).
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest

from bench.cli import main
from bench.control import SelfTunerConfig, desired_poles
from bench.procedures.selftune import Selftune, SelftuneSettings
from bench.runner import Runner
from bench.session import open_rig
from drivers.errors import BadValue
from drivers.profiles import load_profile

FS = 200.0
DESIGN = np.roots(np.r_[1.0, desired_poles(200.0, 0.7, FS)])


class Collect:
    """A stand-in run log that keeps what the runner logs, by topic."""

    def __init__(self) -> None:
        self.topics: dict[str, list[dict]] = {}

    def __getattr__(self, kind: str):
        return lambda message: self.topics.setdefault(kind, []).append(message)

    def attach(self, name: str, data: bytes, media_type: str) -> None:
        self.topics.setdefault("attachments", []).append(name)


def build(settings: SelftuneSettings, rig) -> Selftune:
    (dac, feedback), = rig.profile.axes
    column = [c.name for c in rig.iface.channels].index(feedback.name)
    return Selftune(settings, dac, feedback, column, 1 / rig.iface.interval_s, [dac.safe_code])


@pytest.fixture(scope="module")
def groves():
    """12 s of the square wave, Groves's settings (switch-on after 100 samples); judged from 6.5 s."""
    log = Collect()
    with open_rig("mill", seed=0) as rig:
        proc = build(SelftuneSettings(duration_s=12.0, evaluate_after_s=6.0), rig)
        result = Runner(rig, proc, log).run()
    return proc, result, log


def test_usable_model_after_100_samples_then_the_designed_response(groves):
    proc, result, _ = groves
    assert result["verdict"] == "on-design" and result["switch_on_tick"] == 99 and result["switch_on_s"] == 0.495
    # The real loop, measured from r and y alone: its pole pair's ωn, ζ near the design's 200 rad/s, 0.7.
    assert result["measured_wn_zeta"] == pytest.approx([200.0, 0.7], rel=0.1)
    # Open loop before switch-on: the control is the reference, as applied in DAC codes (9.77 µm).
    np.testing.assert_allclose(np.abs(proc.u[:99]), 2 * 1e4 / 2048)
    assert proc.closed[99:].all() and not proc.closed[:99].any()
    # The square wave averaged over 22 periods: overshoot near the design's 3.975 % (quantised in
    # steps of 0.55 %: one ADC code over 22 periods of a 20 µm step), no steady-state error.
    # Which codes flip depends on floating-point rounding: this run overshoots 3.82 % with
    # OpenBLAS's Intel kernels and 2.71 % with its AMD Zen kernels (OPENBLAS_CORETYPE), while
    # following the designed response more closely (0.41 against 0.61 µm RMS).
    assert result["averaged_periods"] == 22
    assert 2.0 < result["overshoot_pct"] < 8.0
    assert abs(result["steady_state_error_um"]) < 0.5  # a fifth of one ADC code
    assert result["response_vs_design_rms_um"] < 1.0
    assert result["peak_u"] < 100.0  # µm of reference: no runaway control


def test_dominant_closed_loop_poles_sit_at_the_design(groves):
    _, result, _ = groves
    poles = np.array([complex(re, im) for re, im in result["closed_loop_poles"]])
    np.testing.assert_allclose(np.sort_complex(poles[:2]), np.sort_complex(DESIGN), atol=1e-9)
    assert np.all(np.abs(poles[2:]) < 0.1)  # the rest near the origin (Groves table 4.1)
    assert result["controller"]["condition"] < 1e6 and result["controller"]["residual"] < 1e-9


def test_log_carries_model_trace_and_finite_summaries(groves):
    proc, result, log = groves
    json.dumps(result, allow_nan=False)
    models = log.topics["model"]
    switch_on = [m for m in models if "switch_on" in m["events"]]
    assert len(switch_on) == 1 and switch_on[0]["tick"] == 99 and len(switch_on[0]["controller"]["g"]) == 5
    assert all(len(m["theta"]) == 10 and math.isfinite(m["p_trace"]) for m in models)
    traces = log.topics["trace"]
    assert len(traces) == 24 and all(len(t["y"]) == len(t["u"]) == len(t["r"]) == 100 for t in traces)
    for summary in log.topics["cycle"]:
        json.dumps(summary, allow_nan=False)
        assert summary["verdict"] == "ok"
    assert proc.model()["controller"]["h"] == result["controller"]["h"]


def test_control_limit_and_rate_are_enforced_and_counted():
    with open_rig("mill", seed=0) as rig:
        proc = build(SelftuneSettings(tuner=SelfTunerConfig(u_min=-15.0, u_max=15.0, du_max=10.0), duration_s=1.5), rig)
        result = Runner(rig, proc).run()
    assert result["events"]["limit"] > 0 and result["events"]["rate"] > 0
    quantum = 1e4 / 2048  # the control is the nearest DAC code to the tuner's value
    assert np.max(np.abs(proc.u)) <= 15.0 + quantum / 2
    assert np.max(np.abs(np.diff(proc.u))) <= 10.0 + quantum


JACKETING = SelfTunerConfig(converge_tol=1e-2)
"""Groves's jacketing on (freeze at convergence, performance monitor, restart); the rest the defaults."""
CHANGE_TICK = 1000
"""The plant changes 5 s into the run: switch-on, convergence and freezing are long done."""


def run_jacketed(seed: int, change: str | None, duration_s: float = 10.0) -> tuple[Selftune, dict]:
    """`selftune` with jacketing, lockstep, with a ``plant-change`` fault (e.g. ``kgap=50``) at 5 s or none."""
    faults = [] if change is None else [f"plant-change:{change},tick={CHANGE_TICK}"]
    with open_rig("mill", seed=seed, faults=faults) as rig:
        proc = build(SelftuneSettings(tuner=JACKETING, duration_s=duration_s), rig)
        return proc, Runner(rig, proc).run()


@pytest.mark.parametrize("seed, change", [(1, "kgap=50"), (4, "kgap=50"), (0, "kgap=15")])
def test_a_plant_change_mid_run_is_detected_and_retuned(seed, change):
    """The servo-amplifier gain doubled (kgap 25 → 50, modbld's original) or cut (→ 15) at 5 s.

    The mill spring (kmill) is no useful change: the oil column (B·A²/V = 2e10 N/m) is 45 times
    stiffer, so even a tenfold kmill moves the response by nothing measurable. The tuner before
    this test (mean-square restart test, P reset to p0·I, the unrounded u in the regressor)
    re-tuned seed 1 to 133 % overshoot and missed the cut (seed 0) and seed 4's doubling.
    """
    proc, result = run_jacketed(seed, change)
    assert result["restarts_s"], "the plant change was not detected"
    assert CHANGE_TICK / FS <= result["restarts_s"][0] < CHANGE_TICK / FS + 2.5
    # After the last re-tune: the designed response again, no steady-state error.
    assert 0.0 <= result["overshoot_pct"] < 15.0
    assert abs(result["steady_state_error_um"]) < 1.0
    restart = result["restarts"][0]
    assert restart["explained_share"] > JACKETING.restart_share and "re-fit" in restart["why"]
    assert restart["reconverged_s"] is not None and restart["reconverged_s"] > restart["at_s"]
    before, *_ = result["segments"]
    assert before["from_s"] == result["switch_on_s"] == 0.495 and before["to_s"] == restart["at_s"]
    # The re-tuned estimate with its own controller (Kučera removed no factor): dominant poles at the design.
    assert result["design_order"] == result["order"][:2]
    poles = np.array([complex(re, im) for re, im in result["closed_loop_poles"]])
    np.testing.assert_allclose(np.sort_complex(poles[:2]), np.sort_complex(DESIGN), atol=1e-9)
    assert result["peak_u"] <= 100.0 + 2.5  # u_range: ±10 amplitudes, to the nearest 4.9 µm DAC code


@pytest.mark.parametrize("seed", [0, 1])
def test_without_a_plant_change_the_jacketing_never_restarts(seed):
    proc, result = run_jacketed(seed, None)
    assert result["restarts_s"] == [] and result["restarts"] == [] and "restart" not in result["events"]
    assert result["events"]["converged"] == 1 and result["events"]["freeze"] == 1
    (segment,) = result["segments"]
    assert 0.0 <= segment["overshoot_pct"] < 15.0 and abs(segment["steady_state_error_um"]) < 1.0
    # The monitor ran from convergence on, and its figure ends below a restart's.
    assert proc.tuner.monitor is not None and proc.tuner.monitor.explained_share() < JACKETING.restart_share


@pytest.mark.parametrize("change, match", [
    ({"reference": "triangle"}, "reference waveform"),
    ({"hz": 3.0}, "half period at 200 Hz"),
    ({"duration_s": 0.0}, "duration_s"),
    ({"cycle_s": math.nan}, "cycle_s"),
    ({"offset": 2500.0}, "offset"),
    ({"amplitude": 20000.0}, "reference offset ± amplitude on"),
    ({"tuner": SelfTunerConfig(fs=100.0)}, "fs"),
    ({"u_range": 0.0}, "u_range"),
])
def test_bad_settings_are_refused_naming_the_setting(change, match):
    profile = load_profile("mill")
    (dac, feedback), = profile.axes
    with pytest.raises(BadValue, match=match):
        Selftune(SelftuneSettings(**change), dac, feedback, 12, FS, [2048])


def test_cli_json_and_model_file(tmp_path, capsys):
    from logs.reader import RunReader

    out, model = tmp_path / "run.mcap", tmp_path / "model.json"
    code = main(["run", "selftune", "--rig", "mill", "--duration", "2", "--json", "--quiet", "--out", str(out),
                 "--save-model", str(model)])
    report = json.loads(capsys.readouterr().out)
    # 2 s leaves two square-wave periods after the 1 s of settling: the loop measured on them
    # (overshoot 20 % against the design's 4 %) is off design, and the exit code says so.
    assert code == 1 and report["verdict"] == "off-design" and "overshoot" in report["verdict_reason"]
    assert {"switch_on_s", "overshoot_pct", "steady_state_error_um", "closed_loop_poles",
            "measured_closed_loop_poles", "measured_overshoot_pct", "measured_rise_time_s", "tolerance"} <= set(report)
    assert report["restarts"] == [] and [seg["from_s"] for seg in report["segments"]] == [report["switch_on_s"]]
    assert json.loads(model.read_text())["b"] == report["b"]
    with RunReader(out) as log:
        assert [a.name for a in log.attachments] == ["mill.profile.toml", "model.json"]
        assert len(log.messages("/bench/trace")) == 4


@pytest.mark.parametrize("argv, match", [
    (["--zeta", "0"], "zeta"),
    (["--reference", "square", "--hz", "7"], "samples per half period"),
    (["--settle-samples", "-1"], "switch-on rule"),
    (["--restart-share", "1.5"], "--restart-share"),
    (["--restart-inflation", "0.5"], "restart_inflation"),
    (["--u-range", "-1"], "--u-range"),
])
def test_cli_bad_input_exits_2_with_a_clear_message(argv, match, tmp_path, capsys):
    try:
        code = main(["run", "selftune", "--rig", "mill", "--quiet", "--out", str(tmp_path / "x.mcap"), *argv])
    except SystemExit as exc:  # the option's own range, checked as it is parsed
        code = exc.code
    assert code == 2 and match in capsys.readouterr().err


def _plant_change_table(seeds: range, duration_s: float = 12.0) -> tuple[str, int]:
    """The multi-seed table of docs/mill-experiments.md and the number of runs that missed a target.

    Before = from 1 s after switch-on to the change; after = from 1 s after the last restart
    (the procedure's own figures) to the end, or from 1 s after the change in runs without one.
    Targets: the change detected, no restart without one (or before it), overshoot after in
    0–15 %, |steady-state error| below 1 µm.
    """
    unit = "um"
    lines = ["| change at 5 s | seed | restarts s | overshoot before % | sse before µm | tracking before µm "
             "| overshoot after % | sse after µm | tracking after µm | periods after | peak u after µm |",
             "|" + "---|" * 11]
    missed = 0
    for change in (None, "kgap=50", "kgap=15"):
        for seed in seeds:
            proc, result = run_jacketed(seed, change, duration_s)
            before = proc.figures(proc.tuner.switch_on_tick, CHANGE_TICK)
            after = result if change else proc.figures(CHANGE_TICK, proc.k)
            restarts = result["restarts_s"]
            early = [t for t in restarts if t < CHANGE_TICK / FS or change is None]
            overshoot, sse = after["overshoot_pct"], after[f"steady_state_error_{unit}"]
            ok = (not early and (change is None or bool(restarts)) and overshoot is not None
                  and 0.0 <= overshoot <= 15.0 and abs(sse) < 1.0)
            missed += not ok
            label = "none" if change is None else f"kgap 25 → {change.split('=')[1]}"
            lines.append(
                f"| {label} | {seed} | {', '.join(f'{t:.3f}' for t in restarts) or '–'} | "
                f"{before['overshoot_pct']:.1f} | {before[f'steady_state_error_{unit}']:+.2f} | "
                f"{before[f'tracking_rms_{unit}']:.1f} | "
                f"{'–' if overshoot is None else f'{overshoot:.1f}'}{'' if ok else ' **missed**'} | "
                f"{'–' if sse is None else f'{sse:+.2f}'} | {after.get(f'tracking_rms_{unit}', float('nan')):.1f} | "
                f"{after.get('averaged_periods', '–')} | "
                f"{np.max(np.abs(proc.u[CHANGE_TICK:])):.0f} |")
            print(lines[-1], file=sys.stderr, flush=True)
    return "\n".join(lines), missed


if __name__ == "__main__":
    # python tests/test_selftune_mill.py [--full]: seeds 0–7, or 0–15 with --full.
    table, missed = _plant_change_table(range(16 if sys.argv[1:] == ["--full"] else 8))
    print(table)
    print(f"\n{missed} runs missed a target")
    sys.exit(1 if missed else 0)
