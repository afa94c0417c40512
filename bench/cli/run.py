"""`bench run PROCEDURE …`: run a procedure headless, one MCAP log per run.

Progress goes to stderr, one line per cycle; with ``--json`` one JSON object goes to stdout
at the end. Exit code 0 only when the run's verdict is ``ok``; 1 when it ran but did not
succeed (fault, stop, limit); 2 for bad input; 130 when interrupted (the log is finished).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from bench.cli.options import OneLineErrors, add_settings, settings_values
from bench.procedures import specs
from bench.procedures.spec import ProcedureSpec, fields_of
from bench.runner import RunState
from bench.start import RunSettings, check_run_settings, open_run_rig, run_settings, start_run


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
        p = procs.add_parser(spec.name, help=spec.help, description=spec.help)
        add_settings(p, spec.fields())
        add_common(p, spec)
        p.set_defaults(func=lambda args, spec=spec: execute(args, spec))


def _progress(state: RunState, summary: dict[str, Any]) -> None:
    fields = [f"cycle {summary['cycle']:>4}", f"{summary.get('verdict', ''):<7}", f"ticks {summary['ticks']}"]
    for key in ("datum", "duration_s", "sp6"):
        if key in summary:
            fields.append(f"{key} {summary[key]}")
    if "peak_error" in summary:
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
        result = handle.run()
    report = {"procedure": spec.name, "rig": rig.profile.name, "transport": run.transport,
              "log": str(handle.out), **result}
    for missed in report.get("placed_not_armed", ()):
        print(f"warning: fault not armed: {missed}", file=sys.stderr)
    for path, why in report.get("save_failed", {}).items():
        print(f"warning: {path} not written: {why} of {handle.out}", file=sys.stderr)
    if args.json:
        print(json.dumps(report))
    elif not args.quiet:
        print(f"{report['verdict']}: {report['cycles']} cycles, {report['ticks']} ticks, log {handle.out}",
              file=sys.stderr)
    if "reason" in report:  # a run that failed says why, however quiet
        print(f"{report['verdict']}: {report['reason']}", file=sys.stderr)
    if handle.interrupted:
        return 130
    return 0 if report["verdict"] == "ok" else 1
