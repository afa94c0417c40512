"""`bench motion show|check|plot|study|list`: inspect motion files and run the ch. 5.5.3 study.

A MOTION argument is a shipped motion's name (``bench motion list``) or a path to a TOML
file; ``--param NAME=VALUE`` sets its declared parameters. Joint and world motions need a
rig profile to become codes: ``--rig NAME``, or the profile the motion file names.
``--out PNG`` writes a plot; nothing is written anywhere else.
Exit codes: 0 fine, 1 ``check`` found a broken limit, 2 bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from bench.files import check_output_path
from drivers.errors import BadValue

DEFAULT_INTERVAL_S = 0.01


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench motion …``."""
    parser = subparsers.add_parser("motion", help="inspect motions, check them against a rig, plot, study laws",
                                   description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="motion_command", metavar="ACTION", required=True)

    def motion_args(p: argparse.ArgumentParser, png_required: bool = False) -> None:
        p.add_argument("motion", metavar="MOTION", help="a shipped motion name or a path to a .toml file")
        p.add_argument("--out", required=png_required, metavar="PNG", type=_png_path,
                       help="write a PNG of position, velocity and acceleration per axis here")
        p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                       help="set a parameter the motion declares (repeatable)")
        p.add_argument("--rig", metavar="NAME", help="rig profile (name or path); default: the one the motion names")
        p.add_argument("--interval", type=float, metavar="S",
                       help="sample interval in s; default: the motion's, else the rig's, else 0.01")
        p.add_argument("--json", action="store_true", help="machine-readable output")

    show = sub.add_parser("show", help="segments and peak values of a sampled motion")
    motion_args(show)
    show.set_defaults(func=_show)
    check = sub.add_parser("check", help="check a motion against the rig's velocity/acceleration/code limits")
    motion_args(check)
    check.set_defaults(func=_check)
    plot = sub.add_parser("plot", help="PNG of position, velocity and acceleration per axis")
    motion_args(plot, png_required=True)
    plot.set_defaults(func=_plot)
    lister = sub.add_parser("list", help="the shipped motions")
    lister.add_argument("--json", action="store_true", help="machine-readable output")
    lister.set_defaults(func=_list)
    study = sub.add_parser("study", help="Vernon ch. 5.5.3: peak error of sampled laws on an undamped mass-spring")
    study.add_argument("--period-max", type=float, default=10.0, metavar="P", help="largest period ratio T/Tn (10)")
    study.add_argument("--period-step", type=float, default=0.1, metavar="DP", help="period ratio step (0.1)")
    study.add_argument("--sampling", default="16,32,64,128,256,inf", metavar="LIST",
                       help="sampling ratios (samples per motion), comma-separated; inf = continuous")
    study.add_argument("--out", metavar="PNG", type=_png_path, help="also write the curves as a PNG")
    study.add_argument("--json", action="store_true", help="machine-readable output")
    study.set_defaults(func=_study)


# -- loading ----------------------------------------------------------------------------------
def _load(args: argparse.Namespace) -> tuple[Any, Any, Any, list[str]]:
    """(motion, profile or None, sampled, notes) from the common arguments."""
    from bench.motion import load_motion, parse_params
    from drivers.errors import BadValue, ProfileError
    from drivers.profiles import load_profile

    motion = load_motion(args.motion, parse_params(args.param))
    notes, profile = [], None
    if args.rig:
        profile = load_profile(args.rig)
    elif motion.rig:
        try:
            profile = load_profile(motion.rig)
        except ProfileError:
            if motion.units != "codes":
                raise BadValue(f"motion {motion.name} ({motion.units} units) rig", motion.rig,
                               "a rig profile that exists: give --rig NAME") from None
            notes.append(f"rig profile {motion.rig!r} not found: peaks in codes, limits not checked")
    rig_interval = profile.sample_interval_s if profile else DEFAULT_INTERVAL_S
    interval = args.interval or motion.sample_interval_s or rig_interval
    return motion, profile, motion.sample(interval, profile), notes


def _header(motion: Any, profile: Any, sampled: Any) -> dict[str, Any]:
    return {
        "motion": motion.name, "description": motion.description, "source": motion.source, "units": motion.units,
        "axes": list(sampled.axes), "duration_s": round(motion.duration_s, 9), "interval_s": sampled.interval_s,
        "samples": int(sampled.codes.shape[0]), "rig": profile.name if profile else None, "params": dict(motion.params),
    }


def _print_header(head: dict[str, Any], notes: list[str]) -> None:
    print(f"motion {head['motion']} ({head['source']}): {head['description']}")
    params = ", ".join(f"{k}={v}" for k, v in head["params"].items()) or "none"
    print(f"  {head['units']} units, axes {', '.join(head['axes'])}; {head['duration_s']:g} s = "
          f"{head['samples']} samples at {head['interval_s'] * 1e3:g} ms; rig {head['rig'] or '-'}; params {params}")
    for note in notes:
        print(f"  note: {note}")


def _peak_rows(motion: Any, sampled: Any, verdict: Any) -> list[dict[str, Any]]:
    laws = {seg.name: seg.law for seg in motion.segments}
    durations = {seg.name: seg.duration_s for seg in motion.segments}
    spans = {s.name: s for s in sampled.segments}
    rows = []
    for p in verdict.peaks:
        span = spans[p.segment]
        rows.append({"segment": p.segment, "law": laws[p.segment], "duration_s": durations[p.segment],
                     "start": span.start, "stop": span.stop,
                     "tuned": span.tuned, "axis": p.axis, "unit": p.unit, "min_code": p.min_code,
                     "max_code": p.max_code, "peak_velocity": p.peak_velocity, "peak_acceleration": p.peak_acceleration,
                     "violations": [f"{what} {got:.6g} (limit {limit})" for what, got, limit in p.violations]})
    return rows


def _print_rows(rows: list[dict[str, Any]], interval_s: float) -> None:
    print(f"  {'segment':<14}{'law':<10}{'t0 s':>8}{'T s':>8}{'samples':>12} {'tuned':<6}"
          f"{'axis':<12}{'codes':>12}{'peak |v|':>14}{'peak |a|':>14}  unit")
    last = None
    for r in rows:
        first = r["segment"] != last
        last = r["segment"]
        samples, codes = f"{r['start']}..{r['stop']}", f"{r['min_code']}..{r['max_code']}"
        seg = (f"  {r['segment']:<14}{r['law']:<10}{r['start'] * interval_s:>8.3f}"
               f"{r['duration_s']:>8.3f}{samples:>12} "
               f"{'yes' if r['tuned'] else '':<6}") if first else " " * 61
        flag = "  ✗ " + "; ".join(r["violations"]) if r["violations"] else ""
        print(f"{seg}{r['axis']:<12}{codes:>12}{r['peak_velocity']:>14.4g}"
              f"{r['peak_acceleration']:>14.4g}  {r['unit']}{flag}")


# -- commands -----------------------------------------------------------------------------------
def _show(args: argparse.Namespace) -> int:
    from bench.motion import feasibility

    motion, profile, sampled, notes = _load(args)
    verdict = feasibility(sampled, profile)
    head, rows = _header(motion, profile, sampled), _peak_rows(motion, sampled, verdict)
    if args.out:
        _write_plot(motion, sampled, args.out)
    if args.json:
        json.dump({**head, "notes": notes, "segments": rows}, sys.stdout, indent=2)
        print()
        return 0
    _print_header(head, notes)
    _print_rows(rows, sampled.interval_s)
    print("  (peaks per second and per second² of the unit shown)")
    return 0


def _check(args: argparse.Namespace) -> int:
    from bench.motion import feasibility
    from drivers.errors import BadValue

    motion, profile, sampled, notes = _load(args)
    if profile is None:
        raise BadValue(f"bench motion check {motion.name}: rig", None, "a rig profile whose limits apply: --rig NAME")
    verdict = feasibility(sampled, profile)
    errors = [str(e) for e in verdict.errors]
    if args.out:
        _write_plot(motion, sampled, args.out)
    if args.json:
        json.dump({**_header(motion, profile, sampled), "feasible": verdict.ok, "violations": errors,
                   "segments": _peak_rows(motion, sampled, verdict)}, sys.stdout, indent=2)
        print()
    else:
        _print_header(_header(motion, profile, sampled), notes)
        for e in errors:
            print(f"  ✗ {e}")
        verdict_text = "feasible" if verdict.ok else f"NOT feasible ({len(errors)} limits broken)"
        print(f"  verdict: {verdict_text} on rig {profile.name}")
    return 0 if verdict.ok else 1


def _plot(args: argparse.Namespace) -> int:
    motion, _, sampled, notes = _load(args)
    _write_plot(motion, sampled, args.out)
    for note in notes:
        print(f"note: {note}")
    print(f"wrote {args.out}")
    return 0


def _png_path(text: str) -> str:
    """``--out``: a file that can be written, checked before any work (the PNG goes to exactly it)."""
    try:
        check_output_path("--out", Path(text))
    except BadValue as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--out: ")) from None
    return text


def _write_plot(motion: Any, sampled: Any, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n_axes = len(sampled.axes)
    fig, grid = plt.subplots(3, n_axes, figsize=(4.2 * n_axes, 7.5), sharex=True, squeeze=False)
    for j, axis in enumerate(sampled.axes):
        for row, (data, label) in enumerate([(sampled.codes[:, j], "position [codes]"),
                                             (sampled.velocity[:, j], "velocity [codes/s]"),
                                             (sampled.acceleration[:, j], "acceleration [codes/s²]")]):
            ax = grid[row][j]
            ax.plot(sampled.t, data, lw=1.2, drawstyle="steps-post" if row == 0 else "default")
            for span in sampled.segments:
                t0, t1 = span.start * sampled.interval_s, span.stop * sampled.interval_s
                if span.tuned:
                    ax.axvspan(t0, t1, color="tab:orange", alpha=0.12)
                ax.axvline(t0, color="0.8", lw=0.6)
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel(label)
            if row == 0:
                ax.set_title(axis)
        grid[2][j].set_xlabel("t [s]")
    fig.suptitle(f"{motion.name} at {sampled.interval_s * 1e3:g} ms (tuned segments shaded)")
    fig.tight_layout()
    fig.savefig(out, dpi=110, format="png")  # to exactly that path: no ".png" added
    plt.close(fig)


def _list(args: argparse.Namespace) -> int:
    from bench.motion import load_motion, shipped_motions

    motions = {name: load_motion(name) for name in shipped_motions()}
    if args.json:
        print(json.dumps([{"name": name, "units": m.units, "duration_s": m.duration_s, "description": m.description}
                          for name, m in motions.items()]))
        return 0
    for name, motion in motions.items():
        print(f"{name:<14}{motion.units:<7}{motion.duration_s:>7.2f} s  {motion.description}")
    return 0


def _study(args: argparse.Namespace) -> int:
    import numpy as np

    from bench.motion.study import STUDY_LAWS, sampling_study
    from drivers.errors import BadValue

    try:
        ratios = tuple(math.inf if s.strip() == "inf" else float(s) for s in args.sampling.split(","))
    except ValueError:
        raise BadValue("--sampling", args.sampling, "comma-separated numbers or inf") from None
    if not 0 < args.period_step <= args.period_max:
        raise BadValue("--period-step", args.period_step, f"a step in (0, {args.period_max:g}]")
    periods = np.round(np.arange(args.period_step, args.period_max + 1e-9, args.period_step), 10)
    began = time.perf_counter()
    result = sampling_study(periods, ratios)
    elapsed = time.perf_counter() - began
    label = ["inf" if math.isinf(r) else f"{r:g}" for r in result.sampling_ratios]
    if args.json:
        json.dump({"period_ratios": result.period_ratios.tolist(), "sampling_ratios": label, "run_time_s": elapsed,
                   "peak_error": {law: e.tolist() for law, e in result.errors.items()}}, sys.stdout)
        print()
    else:
        print("peak |error| of a unit rest-to-rest law on an undamped mass-spring (Vernon ch. 5.5.3)")
        shown = np.flatnonzero(np.isclose(np.mod(result.period_ratios + 1e-9, 1.0), 0.0, atol=1e-6))
        shown = shown if shown.size else np.arange(result.period_ratios.size)
        for law in STUDY_LAWS:
            print(f"\n{law}: rows period ratio T/Tn, columns sampling ratio (samples per motion)")
            print(f"{'T/Tn':>6}" + "".join(f"{s:>9}" for s in label))
            for i in shown:
                print(f"{result.period_ratios[i]:>6.2f}" + "".join(f"{result.errors[law][k, i]:>9.4f}"
                                                              for k in range(len(label))))
    if args.out:
        _plot_study(result, label, args.out)
    print(f"study: {len(STUDY_LAWS)} laws × {len(label)} sampling ratios × {result.period_ratios.size} period ratios "
          f"in {elapsed * 1e3:.1f} ms" + (f"; wrote {args.out}" if args.out else ""),
          file=sys.stderr if args.json else sys.stdout)
    return 0


def _plot_study(result: Any, labels: list[str], out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    laws = list(result.errors)
    fig, axes = plt.subplots(1, len(laws), figsize=(4.5 * len(laws), 4), sharey=True, squeeze=False)
    for ax, law in zip(axes[0], laws):
        for k, label in enumerate(labels):
            ax.semilogy(result.period_ratios, result.errors[law][k], lw=1.1, label=f"Rs = {label}")
        ax.set_title(law)
        ax.set_xlabel("period ratio T/Tn")
        ax.grid(alpha=0.3, which="both")
    axes[0][0].set_ylabel("peak |error| (unit displacement)")
    axes[0][-1].legend(fontsize=8)
    fig.suptitle("Sampled laws driving an undamped mass-spring (Vernon ch. 5.5.3)")
    fig.tight_layout()
    fig.savefig(out, dpi=110, format="png")  # to exactly that path: no ".png" added
    plt.close(fig)
