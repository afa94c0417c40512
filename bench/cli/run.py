"""`bench run PROCEDURE …`: run a procedure headless, one MCAP log per run.

Progress goes to stderr, one line per cycle. At the end a short result block goes to stdout
(the key figures with units, the verdict and its reason), or with ``--json`` one JSON object
with the same figures and ``verdict_reason``. Exit code 0 only when the verdict is one of
the procedure's success words (``bench run NAME --help`` lists them); 1 when it ran but did
not succeed (a failing verdict, fault, stop, limit); 2 for bad input; 130 when interrupted
(the log is finished).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import textwrap
import threading
from typing import Any

from bench.cli.options import OneLineErrors, add_settings, settings_values
from bench.procedures import specs
from bench.procedures.spec import RUNNER_VERDICTS, ProcedureSpec, fields_of, format_value
from bench.runner import RunState
from bench.start import RunSettings, check_run_settings, open_run_rig, run_settings, start_run
from drivers.errors import BadValue
from drivers.profile import RigProfile
from drivers.profiles import load_profile


def add_common(p: argparse.ArgumentParser, spec: ProcedureSpec) -> None:
    """The options every procedure takes (``--motion`` and ``--param`` only on one that plays a motion)."""
    fields = [f for f in fields_of(RunSettings) if spec.plays_motion or f.setting.scope != "motion"]
    add_settings(p, fields, spec.run_defaults)
    output = p.add_argument_group("output")
    output.add_argument("--json", action="store_true", help="print one JSON result object on stdout at the end")
    output.add_argument("--quiet", action="store_true", help="no progress lines")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench run`` with one subcommand per procedure of the catalogue."""
    run = sub.add_parser("run", help="run a procedure headless", description=__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    procs = run.add_subparsers(dest="procedure", metavar="PROCEDURE", required=True, parser_class=OneLineErrors)
    for spec in specs():
        p = procs.add_parser(spec.name, help=spec.help, description=spec.help, epilog=spec.verdict_help(),
                             formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False)
        _add_options(p, spec)
        p.set_defaults(func=lambda args, spec=spec: execute(args, spec))


def _add_options(p: argparse.ArgumentParser, spec: ProcedureSpec, profile: RigProfile | None = None) -> None:
    """``-h`` and the options of ``bench run NAME``, their help giving ``profile``'s defaults."""
    p.add_argument("-h", "--help", action=_RigHelp, spec=spec,
                   help="show this help with the defaults on the rig given by --rig before it (the demo's "
                        "without) and exit")
    add_settings(p, spec.fields(), spec.defaults_on(profile) if profile is not None else None)
    add_common(p, spec)


class _RigHelp(argparse.Action):
    """``bench run NAME --rig robot --help``: the help with the robot profile's defaults.

    The rig's ``[defaults.NAME]`` table changes the procedure's defaults, and argparse has
    read ``--rig`` by the time it meets ``--help`` after it (else the default rig's).
    """

    def __init__(self, option_strings: list[str], dest: str, spec: ProcedureSpec, help: str | None = None) -> None:
        super().__init__(option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, nargs=0, help=help)
        self.spec = spec

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        rig = getattr(namespace, "rig", None) or RunSettings.rig
        try:
            profile = load_profile(rig)
            note = textwrap.fill(f"Defaults shown are those on rig {profile.name!r} (its profile's "
                                 f"[defaults.{self.spec.name}] table, else the procedure's own): give --rig "
                                 "NAME before --help for another rig's.", width=79)
            shown = OneLineErrors(prog=parser.prog, description=f"{parser.description}\n\n{note}",
                                  epilog=parser.epilog, formatter_class=parser.formatter_class, add_help=False)
            _add_options(shown, self.spec, profile)  # a bad defaults table is refused here
        except BadValue as exc:
            parser.error(str(exc))
        shown.print_help()
        parser.exit()


def _progress(state: RunState, summary: dict[str, Any]) -> None:
    fields = [f"cycle {summary['cycle']:>4}", f"{summary.get('verdict', ''):<7}", f"ticks {summary['ticks']}"]
    for key in ("datum", "duration_s", "sp6"):
        if key in summary:
            fields.append(f"{key} {summary[key]}")
    if "peak_error_whole_cycle" in summary:  # learn: say which rows each peak covers
        fields.append(f"peak error tuned window {summary['peak_error_tuned_window']} "
                      f"whole cycle {summary['peak_error_whole_cycle']}")
    elif "peak_error" in summary:
        fields.append(f"peak error {summary['peak_error']}")
    print("  ".join(fields), file=sys.stderr, flush=True)


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def execute(args: argparse.Namespace, spec: ProcedureSpec) -> int:
    """Open the rig, start the run, drive it to the end, report. Owns every exit path."""
    if threading.current_thread() is threading.main_thread():
        # SIGTERM (a service manager, `kill`) stops the run like Ctrl-C: safe codes, log finished.
        signal.signal(signal.SIGTERM, _terminate)
    run = run_settings(settings_values(args, RunSettings), spec)
    check_run_settings(run)
    with open_run_rig(run) as rig:
        handle = start_run(spec, settings_values(args, spec.settings), run, rig,
                           on_cycle=None if args.quiet else _progress)
        for broken in rig.beyond_limits:
            print(f"warning: beyond the rig's limits (--allow-beyond-limits): {broken}", file=sys.stderr)
        result = handle.run()
    report = {"procedure": spec.name, "rig": rig.profile.name, "transport": run.transport,
              "log": str(handle.out), **result}
    outcome = next((v for v in RUNNER_VERDICTS if v.word == report["verdict"]), None)
    if outcome is not None:  # the runner ended it: its reason, not the procedure's unfinished one
        report["verdict_reason"] = report.get("reason") or outcome.criterion
    for missed in report.get("placed_not_armed", ()):
        print(f"warning: fault not armed: {missed}", file=sys.stderr)
    for path, why in report.get("save_failed", {}).items():
        print(f"warning: {path} not written: {why} of {handle.out}", file=sys.stderr)
    if args.json:
        print(json.dumps(report))
    else:
        print(result_block(spec, report))
    if "reason" in report:  # a run that failed says why, however quiet
        print(f"{report['verdict']}: {report['reason']}", file=sys.stderr)
    if handle.interrupted:
        return 130
    return 0 if report["verdict"] in spec.success_words else 1


def result_block(spec: ProcedureSpec, report: dict[str, Any]) -> str:
    """The human-readable end of a run: its key figures with units, the verdict and why."""
    lines = [f"{spec.name} on {report['rig']}: {report['cycles']} cycles, {report['ticks']} ticks, "
             f"log {report['log']}"]
    for figure in spec.figures:
        value = report.get(figure.key)
        if value is None:
            continue
        shown = value if isinstance(value, str) else _figure_text(value)
        lines.append(f"  {figure.label}: {shown}{' ' + figure.unit if figure.unit else ''}")
    for line in report.get("advice") or ():
        lines.append(f"  advice: {line}")
    why = report.get("verdict_reason") or report.get("reason")
    lines.append(f"verdict: {report['verdict']}" + (f" — {why}" if why else ""))
    return "\n".join(lines)


def _figure_text(value: Any) -> str:
    """A figure as it reads: numbers to 4 significant digits, lists as ``[a, b]``."""
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_figure_text(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{k} {_figure_text(v)}" for k, v in value.items())
    return format_value(value)
