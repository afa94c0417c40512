"""The procedures `bench run` knows: each one's options and how to build it for an open rig."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.control import Reference, SelfTunerConfig
from bench.control.identification import CRITERIA
from bench.procedures.identify import SELECTIONS, Identify, IdentifySettings, clock_from_hold
from bench.procedures.learn import VERNON_BOUNDS, Learn, LearnSettings
from bench.procedures.play import Play
from bench.procedures.selftune import Selftune, SelftuneSettings
from bench.procedures.speedup import SCHEDULES, Speedup, SpeedupSettings
from bench.procedures.tablefile import MEDIA_TYPE, format_table, read_table_file
from bench.session import RigSession
from drivers.errors import BadValue


@dataclass(frozen=True)
class ProcedureSpec:
    """One `bench run NAME`.

    Attributes:
        plays_motion: the procedure plays a motion, so it takes ``--motion`` and ``--param``
            (the others make their own test signals and refuse them).
    """

    name: str
    help: str
    add_options: Callable[[argparse.ArgumentParser], None]
    build: Callable[[argparse.Namespace, RigSession], Any]
    plays_motion: bool = True


def load_sampled_motion(args: argparse.Namespace, rig: RigSession):
    """The ``--motion`` (or the profile's default motion) sampled at the rig's interval, in codes."""
    from bench.motion import load_motion

    name = rig.profile.default_motion if args.motion is None else args.motion  # '' is refused, not the default
    if name is None:
        raise BadValue("--motion", None, f"a motion name or file (rig {rig.profile.name!r} names no default)")
    motion = load_motion(name, args.params)
    return motion, motion.sample(rig.iface.interval_s, rig.profile)


def _play_options(p: argparse.ArgumentParser) -> None:
    from bench.cli.run import whole_number

    p.add_argument("--cycles", type=whole_number, default=3, help="valid cycles to run (default 3)")
    p.add_argument("--table", type=Path, default=None, metavar="PATH",
                   help="play a table saved by learn/speedup --save-table instead of the motion")


class _PlayWithMotion(Play):
    """`Play` of a motion file, which it attaches to the log."""

    def __init__(self, source: str | None, table, cycles: int) -> None:
        super().__init__(table, cycles)
        self._source = source

    def attachments(self) -> list[tuple[str, bytes, str]]:
        """The motion file, as played."""
        return motion_attachment(self._source)


def motion_attachment(source: str | None) -> list[tuple[str, bytes, str]]:
    """The motion file (if it is one) as a run-log attachment."""
    path = Path(source) if source else None
    if path is None or not path.is_file():
        return []
    media = "text/csv" if path.suffix == ".csv" else "application/toml"
    return [(path.name, path.read_bytes(), media)]


def _build_play(args: argparse.Namespace, rig: RigSession) -> Play:
    if args.table is not None:
        if args.params:
            raise BadValue("--param", args.param, "no motion parameters with --table (a saved table plays as it is)")
        return _PlayWithMotion(str(args.table), read_table_file(args.table, "--table", rig.profile), args.cycles)
    motion, sampled = load_sampled_motion(args, rig)
    return _PlayWithMotion(getattr(motion, "source", None), sampled.codes, args.cycles)




# --- learn and speedup ---------------------------------------------------------------------------

def _numbers(text: str) -> list[float]:
    """argparse type: one number or a comma-separated list (one per axis)."""
    try:
        return [float(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or comma-separated numbers, got {text!r}") from None


def _fraction(text: str) -> float:
    """argparse type: a number in [0, 1)."""
    value = float(text)
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1), got {text!r}")
    return value


def _add_learn_settings(p: argparse.ArgumentParser) -> None:
    from bench.cli.run import whole_number

    d = LearnSettings()
    g = p.add_argument_group("learning (Vernon ch. 6)")
    g.add_argument("--gain", type=_numbers, default=[d.gain], metavar="L[,L…]",
                   help=f"learning gain L per axis, 0 < L ≤ 1 (default {d.gain})")
    g.add_argument("--bounds", type=_numbers, default=None, metavar="B[,B…]",
                   help="error bound per axis, codes (default Vernon's 2,3,4 on a 3-axis rig, else 3 per axis)")
    g.add_argument("--lead", type=whole_number, default=d.lead,
                   help=f"phase lead p: sample i learns from the error p samples later (default {d.lead}; 1 = none)")
    g.add_argument("--decay", type=float, default=d.decay,
                   help=f"window exponent at the segment end (default {d.decay:g})")
    g.add_argument("--window-points", type=int, default=d.window_points,
                   help=f"nodes of the window look-up table (default {d.window_points})")
    g.add_argument("--filter", type=_fraction, default=d.filter_pole, metavar="POLE",
                   help=f"single-pole filter on the change, pole in [0, 1); 0 = off (default {d.filter_pole:g})")
    g.add_argument("--cycles-per-datum", type=whole_number, default=d.max_cycles_per_datum,
                   help=f"updates at one datum sample before it is skipped (default {d.max_cycles_per_datum})")
    g.add_argument("--learn-cycles", type=whole_number, default=d.max_cycles,
                   help=f"learning cycles before giving up as not converged (default {d.max_cycles})")
    g.add_argument("--divergence", type=float, default=d.divergence,
                   help=f"stop as diverged when a peak error exceeds this × the best so far + the bound (default {d.divergence:g})")
    g.add_argument("--auto-bounds", type=int, default=0, metavar="N",
                   help="measure the bounds from N ≥ 2 untuned repeatability cycles first (default 0: off)")
    g.add_argument("--bound-sigma", type=float, default=d.bound_sigma,
                   help=f"standard deviations of the scatter an automatic bound allows (default {d.bound_sigma:g})")


def _add_run_outputs(p: argparse.ArgumentParser, envelope: float) -> None:
    p.add_argument("--envelope", type=_numbers, default=[envelope], metavar="E[,E…]",
                   help=f"stop at once if |error| exceeds this anywhere, codes per axis (default {envelope:g})")
    p.add_argument("--save-table", type=Path, default=None, metavar="PATH",
                   help="write the tuned table here (CSV) after every cycle; replay it with play --table")


def _learn_settings(args: argparse.Namespace, n_axes: int) -> LearnSettings:
    if args.auto_bounds:
        bounds = None
    elif args.bounds is not None:
        bounds = args.bounds
    else:
        bounds = list(VERNON_BOUNDS) if n_axes == len(VERNON_BOUNDS) else [3.0]
    return LearnSettings(gain=args.gain, bounds=bounds, lead=args.lead, decay=args.decay,
                         window_points=args.window_points, filter_pole=args.filter,
                         max_cycles_per_datum=args.cycles_per_datum, max_cycles=args.learn_cycles,
                         divergence=args.divergence, envelope=args.envelope, repeat_cycles=args.auto_bounds,
                         bound_sigma=args.bound_sigma)


class _TableKeeper:
    """What `bench run` adds to a tuning procedure: the motion file and the tuned table as outputs.

    The table file is rewritten after every valid cycle (write then rename), so a run that is
    stopped or killed still leaves the last tuned table behind.
    """

    def __init__(self, *args: Any, source: str | None, axes: tuple[str, ...], save_to: Path | None,
                 about: dict[str, Any]) -> None:
        super().__init__(*args)
        self._source, self._axes, self._save_to, self._about = source, tuple(axes), save_to, about

    def attachments(self) -> list[tuple[str, bytes, str]]:
        """The motion file, as tuned."""
        return motion_attachment(self._source)

    def final_attachments(self) -> list[tuple[str, bytes, str]]:
        """The tuned table, for the log's attachments at the end of the run."""
        text = self._table_text()
        return [] if text is None else [("tuned-table.csv", text.encode(), MEDIA_TYPE)]

    def finish_cycle(self, data):  # noqa: ANN001, ANN201 - CycleData → summary, as the procedure's
        summary = super().finish_cycle(data)
        if self._save_to is not None:
            text = self._table_text()
            if text is not None:
                self._save_to.parent.mkdir(parents=True, exist_ok=True)
                partial = self._save_to.with_name(self._save_to.name + ".partial")
                partial.write_text(text)
                partial.replace(self._save_to)
        return summary

    def _table_text(self) -> str | None:
        table = self.tuned_table
        if table is None:
            return None
        return format_table(table, self._axes, {**self._about, "verdict": self.result()["verdict"]})


class _LearnRun(_TableKeeper, Learn):
    """`Learn` as `bench run learn` runs it."""


class _SpeedupRun(_TableKeeper, Speedup):
    """`Speedup` as `bench run speedup` runs it."""


def _learn_options(p: argparse.ArgumentParser) -> None:
    _add_learn_settings(p)
    p.add_argument("--segment", action="append", default=None, metavar="NAME",
                   help="segment to tune (repeatable; default: the motion's tuned segments)")
    p.add_argument("--initial-table", type=Path, default=None, metavar="PATH",
                   help="start learning from this table (one saved by --save-table) instead of the untuned "
                        "motion: a run that was stopped or lost its node resumes where it left off")
    _add_run_outputs(p, LearnSettings().envelope)


def _build_learn(args: argparse.Namespace, rig: RigSession) -> Learn:
    motion, sampled = load_sampled_motion(args, rig)
    names = args.segment or [span.name for span in sampled.segments if span.tuned]
    if not names:
        raise BadValue("--segment", None, "a segment to tune (the motion marks none as tuned)")
    spans = [sampled.segment(name) for name in names]
    proc = _LearnRun(sampled.codes, [(s.start, s.stop) for s in spans], _learn_settings(args, sampled.codes.shape[1]),
                     source=getattr(motion, "source", None), axes=sampled.axes, save_to=args.save_table,
                     about={"procedure": "learn", "motion": motion.name, "params": dict(motion.params),
                            "segments": ",".join(names), "interval_s": sampled.interval_s})
    if args.initial_table is not None:
        where = f"--initial-table {args.initial_table}"
        initial = read_table_file(args.initial_table, "--initial-table", rig.profile)
        if initial.shape != sampled.codes.shape:
            raise BadValue(f"{where} shape", initial.shape,
                           f"{sampled.codes.shape}: the motion's samples and axes (same motion, parameters, interval)")
        # The motion stays the reference (the target response); only the command starts tuned.
        proc.command, proc.best_command = initial.copy(), initial.copy()
    return proc


def _speedup_options(p: argparse.ArgumentParser) -> None:
    from bench.cli.run import whole_number

    d = SpeedupSettings()
    g = p.add_argument_group("speed-up (Vernon ch. 8)")
    g.add_argument("--R", dest="reduction", type=float, default=d.R,
                   help=f"duration reduction factor per cycle, 0 < R < 1 (default {d.R})")
    g.add_argument("--schedule", choices=sorted(SCHEDULES), default=d.schedule,
                   help=f"duration schedule: T(k+1)=R·T(k), or equal steps of 1/T² (default {d.schedule})")
    g.add_argument("--cutoff", type=float, default=d.cutoff,
                   help=f"SP6 below this on any axis means saturation (default {d.cutoff})")
    g.add_argument("--segment", default=None, help="segment to shorten (default: the motion's first tuned one)")
    g.add_argument("--law", default=d.law, help=f"the segment's command law, for SP6 (default {d.law})")
    g.add_argument("--min-duration", type=float, default=d.min_duration_s,
                   help=f"never shorten below this, s (default {d.min_duration_s:g})")
    g.add_argument("--speedup-cycles", type=whole_number, default=d.max_cycles,
                   help=f"speed-up cycles before giving up (default {d.max_cycles})")
    g.add_argument("--velocity-cutoff", type=float, default=d.velocity_cutoff_hz,
                   help=f"corner of the velocity estimate's 2nd-order filter, Hz (default {d.velocity_cutoff_hz:g})")
    g.add_argument("--velocity-lead", type=int, default=None,
                   help="lead compensating that filter, samples (default: its group delay)")
    g.add_argument("--learn", action="store_true", help="then run learn at the chosen duration (ch. 8.5.5)")
    _add_learn_settings(p)
    _add_run_outputs(p, d.envelope)


def _build_speedup(args: argparse.Namespace, rig: RigSession) -> Speedup:
    motion, sampled = load_sampled_motion(args, rig)
    settings = SpeedupSettings(
        R=args.reduction, schedule=args.schedule, cutoff=args.cutoff, segment=args.segment, law=args.law,
        min_duration_s=args.min_duration, max_cycles=args.speedup_cycles, velocity_cutoff_hz=args.velocity_cutoff,
        velocity_lead=args.velocity_lead, envelope=args.envelope,
        learn=_learn_settings(args, sampled.codes.shape[1]) if args.learn else None)
    return _SpeedupRun(sampled, settings, rig.profile, source=getattr(motion, "source", None), axes=sampled.axes,
                       save_to=args.save_table, about={"procedure": "speedup", "motion": motion.name,
                                                       "params": dict(motion.params), "interval_s": sampled.interval_s})


PROCEDURES = [
    ProcedureSpec("play", "send the same command table every cycle and record the response",
                  _play_options, _build_play),
    ProcedureSpec("learn", "self-learning tuning of the command for tracking accuracy (Vernon ch. 6)",
                  _learn_options, _build_learn),
    ProcedureSpec("speedup", "shorten a segment cycle by cycle until the actuators saturate (Vernon ch. 8)",
                  _speedup_options, _build_speedup),
]


# --- sweep and mracs (Vernon ch. 5 and 7; issue 10) ----------------------------------------------

def _per_axis(values: list[float], n_axes: int, what: str) -> list[float]:
    """One value for every axis, or one per axis."""
    if len(values) == 1:
        return values * n_axes
    if len(values) != n_axes:
        raise BadValue(what, values, f"one value or {n_axes}, one per axis")
    return values


def _sweep_options(p: argparse.ArgumentParser) -> None:
    from bench.procedures.sweep import SweepSettings

    d = SweepSettings()
    g = p.add_argument_group("stepped sine (Vernon ch. 5.2)")
    g.add_argument("--axis", action="append", default=None, metavar="NAME",
                   help="axis (DAC name) to sweep, repeatable (default: every axis)")
    g.add_argument("--freqs", type=_numbers, default=None, metavar="F[,F…]",
                   help="frequencies, Hz (default: --points log-spaced from --fmin to --fmax)")
    g.add_argument("--fmin", type=float, default=0.5, help="lowest frequency, Hz (default 0.5)")
    g.add_argument("--fmax", type=float, default=None,
                   help="highest frequency, Hz (default 30, or 0.3 × the sample rate if that is lower)")
    g.add_argument("--points", type=int, default=16, help="frequencies between fmin and fmax (default 16)")
    g.add_argument("--amplitude", type=float, default=d.amplitude, help=f"sine amplitude, codes (default {d.amplitude:g})")
    g.add_argument("--hold", type=_numbers, default=None, metavar="C[,C…]",
                   help="codes the axes hold, the sine's centre (default: the profile's safe codes)")
    g.add_argument("--settle", type=float, default=d.settle_s, help=f"settling per frequency, s (default {d.settle_s:g})")
    g.add_argument("--settle-periods", type=int, default=d.settle_periods,
                   help=f"settling per frequency, periods, if longer (default {d.settle_periods})")
    g.add_argument("--integrate", type=float, default=d.integrate_s,
                   help=f"integration per frequency, s (default {d.integrate_s:g})")
    g.add_argument("--integrate-periods", type=int, default=d.integrate_periods,
                   help=f"integration per frequency, whole periods, if longer (default {d.integrate_periods})")
    g.add_argument("--fit", type=_numbers, default=list(d.orders), metavar="RP,CP,RZ,CZ",
                   help="fit orders: real poles, quadratic poles, real zeros, quadratic zeros (default 1,1,0,0)")
    g.add_argument("--gain-only", action="store_true", help="fit the gain data only (default: gain and phase)")
    g.add_argument("--bode", type=Path, default=None, metavar="PATH", help="write the Bode plot (PNG) here at the end")


def _build_sweep(args: argparse.Namespace, rig: RigSession):
    import numpy as np

    from bench.procedures.sweep import Sweep, SweepSettings

    class _SweepRun(Sweep):
        """`Sweep` that writes its Bode plot to ``--bode`` when done."""

        def finish_cycle(self, data):  # noqa: ANN001, ANN201 - CycleData → summary
            summary = super().finish_cycle(data)
            if self.done and args.bode is not None:
                args.bode.parent.mkdir(parents=True, exist_ok=True)
                args.bode.write_bytes(self.bode_png())
            return summary

    names = [dac.name for dac, _ in rig.profile.axes]
    for name in args.axis or []:
        if name not in names:
            raise BadValue("--axis", name, f"one of {', '.join(names)}")
    orders = tuple(int(v) for v in args.fit)
    if len(orders) != 4 or any(v != o for v, o in zip(args.fit, orders)):
        raise BadValue("--fit", args.fit, "four whole numbers RP,CP,RZ,CZ")
    fmax = args.fmax if args.fmax is not None else min(30.0, 0.3 / rig.iface.interval_s)
    freqs = args.freqs if args.freqs is not None else np.geomspace(args.fmin, fmax, args.points).tolist()
    settings = SweepSettings(tuple(freqs), args.amplitude, args.settle, args.settle_periods, args.integrate,
                             args.integrate_periods, orders, not args.gain_only)
    safe = [float(rig.profile.safe_codes[dac.index]) for dac, _ in rig.profile.axes]
    hold = _per_axis(args.hold, len(names), "--hold") if args.hold else safe
    start = [float(rig.first_scan.codes[_feedback_index(rig)[j]]) for j in range(len(names))]
    axes = [names.index(a) for a in args.axis] if args.axis else list(range(len(names)))
    return _SweepRun(names, axes, hold, start, rig.iface.interval_s,
                     [(dac.min_code, dac.max_code) for dac, _ in rig.profile.axes], settings)


def _feedback_index(rig: RigSession) -> list[int]:
    """Index of each axis's feedback channel in a scan's codes."""
    names = [a.name if a else None for a in rig.iface.channels]
    return [names.index(adc.name) for _, adc in rig.profile.axes]


def _mracs_options(p: argparse.ArgumentParser) -> None:
    from bench.cli.run import whole_number
    from bench.control.mracs import MracsSettings
    from bench.procedures.mracs import TUNINGS, MracsRunSettings

    d, r = MracsSettings(), MracsRunSettings()
    p.set_defaults(interval=d.interval_s)  # table 7.7's 15 ms unless --interval says otherwise
    g = p.add_argument_group("MRACS (Vernon ch. 7; defaults: table 7.7's 15 ms and model)")
    g.add_argument("--plant-hz", type=_numbers, default=[10.0], metavar="F[,F…]",
                   help="nominal natural frequency of each axis's command→feedback loop, Hz (default 10; "
                   "measure it with `bench run sweep`)")
    g.add_argument("--plant-zeta", type=_numbers, default=[0.5], metavar="Z[,Z…]",
                   help="nominal damping ratio of each axis (default 0.5)")
    g.add_argument("--plant-gain", type=_numbers, default=[1.0], metavar="G[,G…]",
                   help="nominal static gain of each axis, feedback per command code (default 1)")
    g.add_argument("--a1", type=float, default=d.a1, help=f"model damping term 2ζωn, 1/s (default {d.a1:g})")
    g.add_argument("--a2", type=float, default=d.a2, help=f"model stiffness term ωn², 1/s² (default {d.a2:g})")
    g.add_argument("--q", type=_numbers, default=list(d.q), metavar="QPOS,QVEL",
                   help=f"diagonal of the Lyapunov Q (default {d.q[0]:g},{d.q[1]:g})")
    g.add_argument("--sigma", type=float, default=d.sigma, help=f"velocity weighting of the adaptation (default {d.sigma:g})")
    for k, what in (("f1", "integral, state terms"), ("f2", "proportional, state terms"),
                    ("f3", "integral, model-input term"), ("f4", "proportional, model-input term")):
        g.add_argument(f"--{k}", type=float, default=getattr(d, k), help=f"adaptation gain: {what} (default {getattr(d, k):g})")
    g.add_argument("--velocity-filter", type=float, default=d.velocity_filter_s, metavar="SECONDS",
                   help=f"time constant of the velocity filter, s (default {d.velocity_filter_s:.4g}: "
                   "table 7.7's decay 0.25 per 15 ms tick)")
    g.add_argument("--tuning", choices=TUNINGS, default=r.tuning,
                   help=f"tuned-segment law: eq. 7.63 or eqs. 7.48–7.52 sampled (default {r.tuning})")
    g.add_argument("--lead-in", type=float, default=r.lead_in_s,
                   help=f"time at the start position before the motion, s (default {r.lead_in_s:g}: 50 ticks of 15 ms)")
    g.add_argument("--cycles", type=whole_number, default=r.cycles, help=f"motions to run (default {r.cycles})")


def _build_mracs(args: argparse.Namespace, rig: RigSession):
    import math

    from bench.control.mracs import MracsSettings, second_order_plant
    from bench.procedures.mracs import MracsRun, MracsRunSettings

    if args.motion is None and rig.profile.default_motion is None:
        args.motion = "vernon-6.14"  # Vernon ran the MRACS on the table 6.14 motion (ch. 7.4.4)
    _, sampled = load_sampled_motion(args, rig)
    n = sampled.codes.shape[1]
    plants = [second_order_plant(2 * math.pi * f, z, g) for f, z, g in
              zip(_per_axis(args.plant_hz, n, "--plant-hz"), _per_axis(args.plant_zeta, n, "--plant-zeta"),
                  _per_axis(args.plant_gain, n, "--plant-gain"))]
    if len(args.q) != 2:
        raise BadValue("--q", args.q, "two weights QPOS,QVEL")
    control = MracsSettings(rig.iface.interval_s, args.a1, args.a2, (args.q[0], args.q[1]), args.sigma,
                            args.f1, args.f2, args.f3, args.f4, args.velocity_filter)
    return MracsRun(sampled, plants, control, MracsRunSettings(args.cycles, args.tuning, args.lead_in),
                    _feedback_index(rig), [(dac.min_code, dac.max_code) for dac, _ in rig.profile.axes])


PROCEDURES += [
    ProcedureSpec("sweep", "stepped-sine frequency response and factored transfer-function fit (Vernon ch. 5.2)",
                  _sweep_options, _build_sweep, plays_motion=False),
    ProcedureSpec("mracs", "model-reference adaptive control with model-based tuned commands (Vernon ch. 7)",
                  _mracs_options, _build_mracs),
]


# --- identify and selftune (Groves ch. 3–4) ------------------------------------------------------

def _axis(args: argparse.Namespace, rig: RigSession):
    """The ``--channel`` axis (default the rig's first): its index, DAC, feedback ADC and scan column."""
    axes = rig.profile.axes
    names = [dac.name for dac, _ in axes]
    if not axes:
        raise BadValue("rig axes", rig.profile.name, "a profile with a DAC that names its feedback channel")
    name = args.channel or names[0]
    if name not in names:
        raise BadValue("--channel", name, f"an axis of rig {rig.profile.name!r}: {', '.join(names)}")
    index = names.index(name)
    dac, feedback = axes[index]
    scanned = [c.name if c is not None else None for c in rig.iface.channels]
    return index, dac, feedback, scanned.index(feedback.name)


def _hold_codes(rig: RigSession) -> list[int]:
    """Every axis at its safe code: the other axes stay put while one loop is tested."""
    return [dac.safe_code for dac, _ in rig.profile.axes]


def _int_list(text: str) -> list[int]:
    """argparse type: ``5``, ``1,2,3`` or a range ``1-6``."""
    try:
        if "-" in text.strip("-"):
            low, high = text.split("-")
            return list(range(int(low), int(high) + 1))
        return [int(part) for part in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected N, N,M,… or N-M, got {text!r}") from None


def _monitor(text: str) -> tuple[str, float] | str | None:
    """argparse type: ``NAME=LIMIT`` (a channel and the |value| at which it saturates), ``none`` or ``auto``."""
    if text.lower() in ("none", "auto"):
        return None if text.lower() == "none" else "auto"
    name, _, limit = text.partition("=")
    try:
        return name, float(limit)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CHANNEL=LIMIT, e.g. SERVOI=50, got {text!r}") from None


class _ModelKeeper:
    """What `bench run` adds to `identify`/`selftune`: the model as a JSON file and a log attachment.

    The file is rewritten (write then rename) after every cycle that has a model, so a run that
    is stopped still leaves the newest model behind.
    """

    _save_to: Path | None = None

    def final_attachments(self) -> list[tuple[str, bytes, str]]:
        """The model, for the log's attachments at the end of the run (none before there is one)."""
        text = self._model_text()
        return [] if text is None else [("model.json", text.encode(), "application/json")]

    def finish_cycle(self, data):  # noqa: ANN001, ANN201 - CycleData → summary, as the procedure's
        summary = super().finish_cycle(data)
        text = self._model_text()
        if self._save_to is not None and text is not None:
            self._save_to.parent.mkdir(parents=True, exist_ok=True)
            partial = self._save_to.with_name(self._save_to.name + ".partial")
            partial.write_text(text)
            partial.replace(self._save_to)
        return summary

    def _model_text(self) -> str | None:
        import json

        model = self.model()
        return None if model is None else json.dumps(model, indent=2) + "\n"


class _IdentifyRun(_ModelKeeper, Identify):
    """`Identify` as `bench run identify` runs it."""


class _SelftuneRun(_ModelKeeper, Selftune):
    """`Selftune` as `bench run selftune` runs it."""


def _add_loop_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--channel", default=None, help="the loop's input: a DAC axis of the rig (default the first)")
    p.add_argument("--offset", type=float, default=0.0,
                   help="operating point the test works about, units of the channel (default 0)")
    p.add_argument("--save-model", type=Path, default=None, metavar="PATH",
                   help="write the model here (JSON); it is also attached to the run log")


def _identify_options(p: argparse.ArgumentParser) -> None:
    from bench.cli.run import whole_number

    d = IdentifySettings()
    p.add_argument("--method", choices=["prbs", "sine-sweep"], default="prbs",
                   help="prbs: this PRBS/ARX test (default); sine-sweep: the stepped-sine test, run as "
                        "`bench run sweep` with its options")
    g = p.add_argument_group("PRBS test (Groves §3.3); the sample rate is the rig's, set with --interval")
    g.add_argument("--register", type=int, default=d.register,
                   help=f"shift-register stages, 2..11 except 8 (default {d.register})")
    g.add_argument("--clock", type=float, default=None,
                   help=f"PRBS clock, Hz; the sample rate must be an integer multiple (default {d.clock_hz:g})")
    g.add_argument("--hold", type=float, default=None,
                   help="samples per PRBS bit, instead of --clock (clock = sample rate / hold)")
    g.add_argument("--amplitude", type=float, default=d.amplitude,
                   help=f"PRBS level, ± about the offset, units of the channel (default {d.amplitude:g})")
    g.add_argument("--periods", type=whole_number, default=d.periods,
                   help=f"whole PRBS periods kept per record (default {d.periods})")
    g.add_argument("--settle-periods", type=whole_number, default=d.settle_periods,
                   help=f"leading periods dropped while the response settles (default {d.settle_periods})")
    g.add_argument("--fractional-clock", action="store_true",
                   help="allow a clock that does not divide the sample rate (Groves's noisy-correlation case)")
    g.add_argument("--monitor", type=_monitor, default="auto", metavar="CHANNEL=LIMIT",
                   help="channel watched for actuator saturation and its limit (default SERVOI=50 when the "
                        "rig has SERVOI, the mill's 50 mA valve; 'none' for no monitor)")
    a = p.add_argument_group("model (Groves §3.4)")
    a.add_argument("--na", type=_int_list, default=list(d.na_values), metavar="N|N,M|N-M",
                   help="A orders searched (default 1-6)")
    a.add_argument("--nb", type=_int_list, default=None, metavar="N|N,M|N-M",
                   help="B lengths searched (default: nb = na, Groves's ARX(n, n))")
    a.add_argument("--nk", type=_int_list, default=list(d.nk_values), metavar="N|N,M|N-M",
                   help="delays searched, samples (default 1-3)")
    a.add_argument("--criterion", choices=list(CRITERIA), default=d.criterion,
                   help=f"information criterion ranking the structures (default {d.criterion})")
    a.add_argument("--select", choices=list(SELECTIONS), default=d.select,
                   help="validation: fewest parameters within --fit-margin of the best validation fit "
                        "(Groves); criterion: the criterion's choice (default validation)")
    a.add_argument("--fit-margin", type=float, default=d.fit_margin,
                   help=f"validation-fit margin of --select validation, percentage points (default {d.fit_margin:g})")
    a.add_argument("--max-hz", type=float, default=d.max_hz,
                   help=f"top of the model/data frequency-response comparison, Hz (default {d.max_hz:g})")
    a.add_argument("--lags", type=whole_number, default=None, help="impulse-response samples (default 0.2 s worth)")
    a.add_argument("--min-fit", type=float, default=d.min_fit_pct,
                   help=f"cross-validation fit below which the verdict is poor-fit, %% (default {d.min_fit_pct:g})")
    _add_loop_options(p)


def _build_identify(args: argparse.Namespace, rig: RigSession) -> Identify:
    index, dac, feedback, _ = _axis(args, rig)
    sample_hz = 1.0 / rig.iface.interval_s
    if args.hold is not None:
        clock = clock_from_hold(args.hold, sample_hz)
        if args.clock is not None and not math.isclose(args.clock, clock, rel_tol=1e-9):
            raise BadValue("--clock with --hold", (args.clock, args.hold),
                           f"a clock of sample rate / hold = {clock:g} Hz, or only one of the two")
    else:
        clock = IdentifySettings.clock_hz if args.clock is None else args.clock
    scanned = list(rig.iface.channels)
    monitor = args.monitor
    if monitor == "auto":
        monitor = ("SERVOI", 50.0) if any(c is not None and c.name == "SERVOI" for c in scanned) else None
    settings = IdentifySettings(
        register=args.register, clock_hz=clock, amplitude=args.amplitude, periods=args.periods,
        settle_periods=args.settle_periods, offset=args.offset, na_values=tuple(args.na), nk_values=tuple(args.nk),
        nb_values=None if args.nb is None else tuple(args.nb), criterion=args.criterion, select=args.select,
        fit_margin=args.fit_margin, max_hz=args.max_hz, lags=args.lags, min_fit_pct=args.min_fit,
        fractional_clock=args.fractional_clock, saturation=monitor)
    proc = _IdentifyRun(settings, dac, feedback, sample_hz, scanned, _hold_codes(rig), index)
    proc._save_to = args.save_model
    return proc


def _selftune_options(p: argparse.ArgumentParser) -> None:
    from bench.cli.run import whole_number

    d, c = SelftuneSettings(), SelfTunerConfig()
    g = p.add_argument_group("reference and run (SPEC §7.3)")
    g.add_argument("--reference", choices=[r.value for r in Reference], default=d.reference,
                   help=f"reference waveform (default {d.reference})")
    g.add_argument("--amplitude", type=float, default=d.amplitude,
                   help=f"reference level, units of the loop (default {d.amplitude:g})")
    g.add_argument("--hz", type=float, default=d.hz, help=f"square-wave / sine frequency, Hz (default {d.hz:g})")
    g.add_argument("--step-at", type=float, default=d.step_at_s, help=f"time of the step, s (default {d.step_at_s:g})")
    g.add_argument("--duration", type=float, default=d.duration_s, help=f"run length, s (default {d.duration_s:g})")
    g.add_argument("--cycle", type=float, default=d.cycle_s,
                   help=f"length of one logged cycle, s (default {d.cycle_s:g})")
    g.add_argument("--evaluate-after", type=float, default=d.evaluate_after_s,
                   help=f"settling after switch-on (or a restart) before the response is judged, s "
                        f"(default {d.evaluate_after_s:g})")
    t = p.add_argument_group("self-tuner (Groves §4, App. B8)")
    t.add_argument("--na", type=int, default=c.na, help=f"A coefficients (default {c.na})")
    t.add_argument("--nb", type=int, default=c.nb, help=f"B coefficients (default {c.nb})")
    t.add_argument("--nk", type=int, default=c.nk, help=f"input delay, samples (default {c.nk})")
    t.add_argument("--wn", type=float, default=c.wn, help=f"desired natural frequency, rad/s (default {c.wn:g})")
    t.add_argument("--zeta", type=float, default=c.zeta, help=f"desired damping ratio (default {c.zeta:g})")
    t.add_argument("--lam", type=float, default=c.lam, help=f"RLS forgetting factor (default {c.lam:g})")
    t.add_argument("--p0", type=float, default=c.p0, help=f"initial and reset covariance (default {c.p0:g})")
    t.add_argument("--plain-rls", action="store_true", help="plain RLS instead of the UD-factorised form")
    t.add_argument("--trace-max", type=float, default=c.trace_max, help="covariance trace bound (default none)")
    t.add_argument("--kucera-tol", type=float, default=c.kucera_tol,
                   help=f"Kucera common-factor tolerance (default {c.kucera_tol:g}; 0 skips it)")
    t.add_argument("--max-condition", type=float, default=c.max_condition,
                   help=f"refuse syntheses worse conditioned than this (default {c.max_condition:g})")
    t.add_argument("--settle-samples", type=int, default=c.settle_samples,
                   help=f"switch on at this sample (default {c.settle_samples}, 0.5 s at 200 Hz; "
                        "-1 = only on convergence)")
    t.add_argument("--converge-tol", type=float, default=c.converge_tol,
                   help="relative change of θ over the window that counts as converged (default none: off)")
    t.add_argument("--converge-window", type=whole_number, default=c.converge_window,
                   help=f"samples of the convergence test (default {c.converge_window})")
    t.add_argument("--no-freeze", action="store_true", help="keep estimating after convergence")
    t.add_argument("--monitor-window", type=whole_number, default=c.monitor_window,
                   help=f"samples over which the performance monitor weighs the prediction error after "
                        f"convergence (default {c.monitor_window}, 1 s at 200 Hz)")
    t.add_argument("--restart-share", type=float, default=c.restart_share,
                   help=f"restart when a re-fit of the model would remove more than this share of the "
                        f"prediction error over the monitor window (default {c.restart_share:g})")
    t.add_argument("--restart-inflation", type=float, default=c.restart_inflation,
                   help=f"a restart multiplies the estimator covariance by this (default {c.restart_inflation:g}; "
                        "0 resets it to --p0 instead)")
    t.add_argument("--error-floor", type=float, default=c.error_floor,
                   help="RMS prediction error never counted as degraded, units (default 0)")
    t.add_argument("--theta-limit", type=float, default=c.theta_limit,
                   help=f"|θ| beyond this is a diverging estimate (default {c.theta_limit:g})")
    t.add_argument("--jump-threshold", type=float, default=c.jump_threshold,
                   help="a jump in y larger than this resets the covariance, units (default none)")
    t.add_argument("--u-range", type=float, default=d.u_range,
                   help=f"keep the control within ± this many reference amplitudes of the offset "
                        f"(default {d.u_range:g}; 0 = only the channel's limits and --u-min/--u-max)")
    t.add_argument("--u-min", type=float, default=c.u_min, help="lowest control, units about the offset "
                   "(default: the channel's limit)")
    t.add_argument("--u-max", type=float, default=c.u_max, help="highest control (default: the channel's limit)")
    t.add_argument("--du-max", type=float, default=c.du_max, help="largest control change per sample (default none)")
    _add_loop_options(p)


def _build_selftune(args: argparse.Namespace, rig: RigSession) -> Selftune:
    index, dac, feedback, column = _axis(args, rig)
    sample_hz = 1.0 / rig.iface.interval_s
    tuner = SelfTunerConfig(
        na=args.na, nb=args.nb, nk=args.nk, fs=sample_hz, wn=args.wn, zeta=args.zeta, lam=args.lam, p0=args.p0,
        ud=not args.plain_rls, trace_max=args.trace_max, kucera_tol=args.kucera_tol or None,
        max_condition=args.max_condition, settle_samples=None if args.settle_samples == -1 else args.settle_samples,
        converge_window=args.converge_window, converge_tol=args.converge_tol,
        freeze_when_converged=not args.no_freeze, monitor_window=args.monitor_window, restart_share=args.restart_share,
        restart_inflation=args.restart_inflation or None, error_floor=args.error_floor,
        theta_limit=args.theta_limit, jump_threshold=args.jump_threshold, u_min=args.u_min, u_max=args.u_max,
        du_max=args.du_max)
    settings = SelftuneSettings(tuner=tuner, reference=args.reference, amplitude=args.amplitude, hz=args.hz,
                                step_at_s=args.step_at, duration_s=args.duration, cycle_s=args.cycle,
                                offset=args.offset, evaluate_after_s=args.evaluate_after, seed=args.seed,
                                u_range=args.u_range or None)
    proc = _SelftuneRun(settings, dac, feedback, column, sample_hz, _hold_codes(rig), index)
    proc._save_to = args.save_model
    return proc


PROCEDURES += [
    ProcedureSpec("identify", "PRBS test and ARX identification of a rig loop (Groves ch. 3)",
                  _identify_options, _build_identify, plays_motion=False),
    ProcedureSpec("selftune", "pole-placement self-tuning control of a rig loop (Groves ch. 4)",
                  _selftune_options, _build_selftune, plays_motion=False),
]
