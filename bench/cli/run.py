"""`bench run PROCEDURE …`: run a procedure headless, one MCAP log per run.

Progress goes to stderr, one line per cycle; with ``--json`` one JSON object goes to stdout
at the end. Exit code 0 only when the run's verdict is ``ok``; 1 when it ran but did not
succeed (fault, stop, limit); 2 for bad input; 130 when interrupted (the log is finished).
"""

from __future__ import annotations

import argparse
import json
import platform
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from drivers.errors import BadValue

def parse_plant_params(items: list[str]) -> dict[str, Any]:
    """``["payload_kg=16.2", "axis2.mass_kg=40"]`` → ``{"payload_kg": 16.2, "axis2": {"mass_kg": 40.0}}``.

    Values are TOML values (numbers, true/false, quoted strings), so they type-check exactly as
    the same keys in a profile file would.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, eq, text = item.partition("=")
        if not eq or not key.strip():
            raise BadValue("--plant-param", item, "KEY=VALUE, e.g. payload_kg=16.2")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            raise BadValue(f"--plant-param {key}", text, "a TOML value: a number, true/false or a quoted string") from None
        *path, leaf = key.strip().split(".")
        table = out
        for part in path:
            table = table.setdefault(part, {})
        table[leaf] = value
    return out


def whole_number(text: str, least: int = 1) -> int:
    """argparse type: an integer ≥ ``least`` (1 unless bound otherwise, as `seed` does)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"expected at least {least}, got {value}")
    return value


def seed(text: str) -> int:
    """argparse type of ``--seed``: a whole number ≥ 0 (numpy's generators take no negative seed)."""
    return whole_number(text, 0)


def add_common(p: argparse.ArgumentParser, plays_motion: bool = True) -> None:
    """Options every procedure takes (``--motion`` and ``--param`` only on one that ``plays_motion``)."""
    g = p.add_argument_group("rig and run")
    g.add_argument("--rig", default="demo", help="rig profile name or path to a .toml profile (default: demo)")
    g.add_argument("--transport", default="virtual",
                   help="transport URL: virtual (embedded rig, default), virtual:CH, socketcan:IF, udp_multicast:GROUP")
    g.add_argument("--node", type=int, default=1, help="node id 1..15 (default 1)")
    g.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep", help="clock mode (default lockstep)")
    g.add_argument("--interval", type=float, default=None, help="sample interval, s (default: the profile's)")
    g.add_argument("--seed", type=seed, default=0, help="seed of the embedded rig's noise and faults (default 0)")
    g.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="arm a fault on the embedded rig, e.g. mux-slip:rate=0.01, or place it at a row of a "
                        "cycle, e.g. valve-stick:cycle=4,row=35,ticks=30 (repeatable)")
    if plays_motion:
        g.add_argument("--motion", default=None, help="shipped motion name or path to a motion .toml")
        g.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                       help="set a motion parameter, e.g. rise=1.5 (repeatable)")
    else:
        p.set_defaults(motion=None, param=[])  # no options, but every run's Namespace has them
    g.add_argument("--allow-beyond-limits", action="store_true",
                   help="run a motion or table beyond the profile's code range, velocity or acceleration limits "
                        "(refused otherwise); what it breaks is logged and kept in the run's parameters")
    g.add_argument("--plant-param", action="append", default=[], metavar="KEY=VALUE",
                   help="override a [plant] key of the embedded rig's profile, e.g. payload_kg=16.2 or "
                        "axis2.mass_kg=40 (repeatable)")
    g.add_argument("--window", type=whole_number, default=8, help="DAC frames in flight when streaming (default 8)")
    g.add_argument("--max-cycles", type=whole_number, default=1000, help="hard cap on cycles attempted")
    g.add_argument("--out", type=Path, default=None, help="log file (default runs/<time>-<procedure>-<rig>.mcap)")
    g.add_argument("--json", action="store_true", help="print one JSON result object on stdout at the end")
    g.add_argument("--quiet", action="store_true", help="no progress lines")


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``bench run``."""
    from bench.cli.procedures import PROCEDURES

    run = sub.add_parser("run", help="run a procedure headless", description=__doc__,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    procs = run.add_subparsers(dest="procedure", metavar="PROCEDURE", required=True)
    for spec in PROCEDURES:
        p = procs.add_parser(spec.name, help=spec.help, description=spec.help)
        add_common(p, spec.plays_motion)
        spec.add_options(p)
        p.set_defaults(func=lambda args, build=spec.build: execute(args, build))


def default_log_path(procedure_name: str, rig: str) -> Path:
    """``runs/<UTC time>-<procedure>-<rig>.mcap``."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path("runs") / f"{stamp}-{procedure_name}-{Path(rig).stem}.mcap"


def versions() -> dict[str, str]:
    """Versions of what shaped the run."""
    out = {"python": platform.python_version()}
    for dist in ("hil-bench", "python-can", "cantools", "mcap", "numpy", "scipy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _progress(state, summary: dict[str, Any]) -> None:
    fields = [f"cycle {summary['cycle']:>4}", f"{summary.get('verdict', ''):<7}", f"ticks {summary['ticks']}"]
    for key in ("datum", "duration_s", "sp6"):
        if key in summary:
            fields.append(f"{key} {summary[key]}")
    if "peak_error" in summary:
        fields.append(f"peak error {summary['peak_error']}")
    print("  ".join(fields), file=sys.stderr, flush=True)


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def attach(log: Any, proc: Any, which: str) -> None:
    """Attach what the procedure offers: ``attachments()`` (inputs) or ``final_attachments()`` (results)."""
    for name, data, media in getattr(proc, which, lambda: [])():
        log.attach(name, data, media)


def run_metadata(args: argparse.Namespace, procedure: str, rig: str, transport: str, interval_s: float,
                 **extra: Any) -> dict[str, Any]:
    """The log's ``run`` record: procedure, rig, transport, every parameter, seed, versions."""
    parameters = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
                  if k not in ("func", "json", "quiet", "params")}
    return {"procedure": procedure, "rig": rig, "transport": transport, "parameters": parameters,
            "seed": args.seed, "versions": versions(), "mode": args.mode, "interval_s": interval_s, **extra}


def execute(args: argparse.Namespace, build: Callable[[argparse.Namespace, Any], Any]) -> int:
    """Open the rig and the log, run the procedure, report. Owns every exit path."""
    from bench.fault_placement import split_faults
    from bench.runner import RunOptions, Runner
    from bench.session import open_rig
    from logs.writer import RunLog

    from bench.motion import parse_params

    if threading.current_thread() is threading.main_thread():
        # SIGTERM (a service manager, `kill`) stops the run like Ctrl-C: safe codes, log finished.
        signal.signal(signal.SIGTERM, _terminate)
    params = parse_params(args.param)
    args.beyond_limits = []  # what a motion or table breaks of the envelope, when --allow-beyond-limits lets it run
    out = args.out or default_log_path(args.procedure, args.rig)
    armed, placed = split_faults(args.fault)
    with open_rig(args.rig, args.transport, seed=args.seed, mode=args.mode, interval_s=args.interval,
                  faults=armed, node=args.node, plant_params=parse_plant_params(args.plant_param)) as rig:
        args.params = params
        proc = build(args, rig)
        run_meta = run_metadata(args, args.procedure, rig.profile.name, args.transport, rig.iface.interval_s)
        # The runner checks its inputs (the scan list, placed faults) before a log file exists.
        runner = Runner(rig, proc, None, RunOptions(max_cycles=args.max_cycles, window=args.window,
                                                    cycle_faults=tuple(placed)),
                        on_cycle=None if args.quiet else _progress)
        runner.log = log = RunLog(out, run=run_meta)
        interrupted = False
        attach(log, proc, "attachments")
        for broken in args.beyond_limits:
            print(f"warning: beyond the rig's limits (--allow-beyond-limits): {broken}", file=sys.stderr)
            log.event({"t": 0.0, "kind": "beyond-limits", "message": broken, "data": {}})
        try:
            try:
                runner.run()
            except KeyboardInterrupt:
                interrupted = True
                runner.state.verdict = "interrupted"
        finally:
            result = runner.result()
            attach(log, proc, "final_attachments")  # what the run produced: a tuned table, a model
            log.close(result=result)
    report = {"procedure": args.procedure, "rig": rig.profile.name, "transport": args.transport,
              "log": str(out), **result}
    for missed in report.get("placed_not_armed", ()):
        print(f"warning: fault not armed: {missed}", file=sys.stderr)
    if args.json:
        print(json.dumps(report))
    elif not args.quiet:
        print(f"{report['verdict']}: {report['cycles']} cycles, {report['ticks']} ticks, log {out}", file=sys.stderr)
    if "reason" in report:  # a run that failed says why, however quiet
        print(f"{report['verdict']}: {report['reason']}", file=sys.stderr)
    if interrupted:
        return 130
    return 0 if report["verdict"] == "ok" else 1
