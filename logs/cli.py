"""``bench logs info|cycles|show|export|plot|compare|verify|recover`` (SPEC §8, §10).

Every command reads run logs only and takes ``--json`` for one JSON document on stdout.
Exit codes: 0 success; 1 ``verify`` found problems, ``recover`` could not keep everything,
or ``info``/``cycles`` read a damaged file (what they show is what could be read, and
stderr says what could not); 2 bad input (raised as :class:`drivers.errors.BadValue` and
printed by ``bench.cli.main``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

_HELP = {
    "info": "run metadata, topics, message counts, duration, result and damage (exit 1 if damaged)",
    "cycles": "one row per cycle: the per-cycle summary and faults",
    "show": "one cycle's summary, series statistics and events",
    "export": "write samples, cycles and traces as CSV or NPZ",
    "plot": "draw a PNG (series of a cycle, convergence, SP1..SP6, model)",
    "compare": "two runs side by side, per cycle and overall",
    "verify": "check CRCs, schemas, tick continuity and cycle count (exit 1 on any problem)",
    "recover": "rewrite an unfinished or damaged log with a summary, keeping every intact cycle "
    "(exit 1 if anything was lost)",
}


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``bench logs`` and its sub-commands."""
    logs = subparsers.add_parser("logs", help="inspect, export, plot, verify and recover run logs")
    sub = logs.add_subparsers(dest="logs_command", metavar="SUBCOMMAND", required=True)

    def command(name: str, handler: Any, *files: str) -> argparse.ArgumentParser:
        parser = sub.add_parser(name, help=_HELP[name], description=_HELP[name])
        for file_arg in files:
            parser.add_argument(file_arg, help="an MCAP run log" if file_arg != "OUT" else "the file to write")
        parser.add_argument("--json", action="store_true", help="print one JSON document instead of text")
        parser.set_defaults(func=handler)
        return parser

    command("info", _info, "FILE")
    command("cycles", _cycles, "FILE")
    command("show", _show, "FILE").add_argument("--cycle", type=int, required=True, help="cycle number (from 0)")
    export = command("export", _export, "FILE")
    export.add_argument("--format", choices=["csv", "npz"], default="csv", help="file format (default csv)")
    export.add_argument("--out", required=True, help="directory to write into")
    plot = command("plot", _plot, "FILE")
    plot.add_argument("--cycle", type=int, help="one cycle (default: the whole run)")
    plot.add_argument(
        "--what",
        default="command,response,error",
        help="command,response,error (any mix) | convergence | sp | model (default command,response,error)",
    )
    plot.add_argument("--time", metavar="T0:T1", help="only this window of the series plots, s (e.g. 16:18)")
    plot.add_argument("--out", required=True, help="PNG file to write")
    command("compare", _compare, "A", "B")
    command("verify", _verify, "FILE")
    command("recover", _recover, "IN", "OUT")


def _emit(args: argparse.Namespace, document: Any, text: str) -> None:
    from logs.writer import encode

    print(json.dumps(json.loads(encode(document)), indent=2) if args.json else text)


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_fmt(v)}" for k, v in value.items()) or "-"
    return "-" if value is None else str(value)


def _short(value: Any) -> str:
    """A value for one line of text: a long list or table by its size (``--json`` has it whole)."""
    shown = _fmt(value)
    if len(shown) <= 60:
        return shown
    return f"({len(value)} values)" if isinstance(value, (list, dict)) else shown[:57] + "…"


def _info(args: argparse.Namespace) -> int:
    from logs.inspect import info
    from logs.reader import RunReader

    with RunReader(args.FILE) as reader:
        doc = info(reader)
    state = "DAMAGED" if doc["damage"] else "finished" if doc["finished"] else "UNFINISHED"
    lines = [f"{doc['path']}  ({doc['size_bytes']} bytes, {state})"]
    lines += [f"  damaged: {text}" for text in doc["damage"]]
    if not doc["finished"] and not doc["damage"]:
        lines.append(f"  unfinished: {doc['unfinished_reason']}")
    lines.append(f"  start {doc['start']}, duration {doc['duration_s']:.3f} s, {doc['messages']} messages")
    for key, value in doc["run"].items():
        shown = _fmt(value)
        if "\n" in shown or len(shown) > 100:
            shown = f"({len(shown)} characters)"
        lines.append(f"  run.{key}: {shown}")
    lines.append(f"  result: {_fmt(doc['result']) if doc['result'] else '(none: the run did not finish)'}")
    for topic, entry in doc["topics"].items():
        lines.append(f"  {topic:<16} {entry['count']:>9}  {entry['schema']}")
    for attachment in doc["attachments"]:
        name, media, size = attachment["name"], attachment["media_type"], attachment["size_bytes"]
        lines.append(f"  attachment {name} ({media}, {size} bytes)")
    _emit(args, doc, "\n".join(lines))
    return 1 if doc["damage"] else 0


def _damaged(path: str, found: list[str]) -> int:
    """Say on stderr that a log is damaged (what was shown is what could be read): exit 1."""
    if not found:
        return 0
    print(f"bench: {path} is damaged; shown is what could be read (`bench logs recover` keeps every intact cycle):",
          file=sys.stderr)
    for text in found:
        print(f"  {text}", file=sys.stderr)
    return 1


def _cycles(args: argparse.Namespace) -> int:
    from logs.inspect import cycles, damage
    from logs.reader import RunReader

    with RunReader(args.FILE) as reader:
        rows = cycles(reader)
        found = damage(reader)
    fixed = ["cycle", "ticks", "verdict", "peak_error", "mean_error", "faults"]
    lines = ["  ".join(f"{name:<12}" for name in fixed) + "  other"]
    for row in rows:
        other = {k: v for k, v in row.items() if k not in fixed and k not in ("t", "first_tick")}
        shown = dict(row)
        if isinstance(row.get("faults"), list):  # one description per fault: count them here
            shown["faults"] = f"{len(row['faults'])} fault(s)"
        lines.append("  ".join(f"{_fmt(shown.get(name)):<12}" for name in fixed) + "  " + _fmt(other))
    if not rows:
        lines.append("(no completed cycles)" if not found else "(no readable cycles)")
    _emit(args, rows, "\n".join(lines))
    return _damaged(args.FILE, found)


def _show(args: argparse.Namespace) -> int:
    from logs.inspect import show
    from logs.reader import RunReader

    with RunReader(args.FILE) as reader:
        doc = show(reader, args.cycle)
    lines = [f"cycle {doc['cycle']}: {_fmt(doc['summary'])}", f"  ticks logged: {doc['ticks_logged']}"]
    for name, stats in doc["series"].items():
        lines.append(f"  {name:<9} " + "  ".join(f"{k} {_fmt(v)}" for k, v in stats.items()))
    for event in doc["events"]:
        lines.append(f"  event t={_fmt(event.get('t'))} {event.get('kind')}: {event.get('message')}")
    _emit(args, doc, "\n".join(lines))
    return 0


def _export(args: argparse.Namespace) -> int:
    from logs.inspect import export
    from logs.reader import RunReader

    with RunReader(args.FILE) as reader:
        files = export(reader, args.format, args.out)
    _emit(args, {"files": files}, "\n".join(files))
    return 0


def _plot(args: argparse.Namespace) -> int:
    from drivers.errors import BadValue
    from logs.plot import plot
    from logs.reader import RunReader

    window = None
    if args.time is not None:
        try:
            t0, t1 = (float(part) for part in args.time.split(":"))
        except ValueError:
            raise BadValue("--time", args.time, "T0:T1 in seconds, e.g. 16:18") from None
        if not (math.isfinite(t0) and math.isfinite(t1) and t0 < t1):
            raise BadValue("--time", args.time, "T0:T1 with finite T0 < T1")
        window = (t0, t1)
    with RunReader(args.FILE) as reader:
        path = plot(reader, args.out, args.what, args.cycle, window)
    _emit(args, {"png": path}, path)
    return 0


def _compare(args: argparse.Namespace) -> int:
    from logs.inspect import compare
    from logs.reader import RunReader

    with RunReader(args.A) as a, RunReader(args.B) as b:
        doc = compare(a, b)
    lines = [f"A {doc['a']}", f"B {doc['b']}"]
    for section in ("run", "result"):
        differences = doc[f"{section}_differences"]
        if not differences:
            lines.append(f"  {section}: the same")
        for key, pair in differences.items():
            lines.append(f"  {section}.{key}: A {_short(pair['a'])} | B {_short(pair['b'])}")
    lines.append(f"{'cycle':<6} {'A peak_error':<24} {'B peak_error':<24} change")
    for row in doc["cycles"]:
        peak_a = _fmt((row["a"] or {}).get("peak_error"))
        peak_b = _fmt((row["b"] or {}).get("peak_error"))
        change = _fmt(row.get("change", {}).get("peak_error"))
        lines.append(f"{_fmt(row['cycle']):<6} {peak_a:<24} {peak_b:<24} {change}")
    for side in ("a", "b"):
        lines.append(f"overall {side.upper()}: {_fmt(doc['overall'][side])}")
    _emit(args, doc, "\n".join(lines))
    return 0


def _verify(args: argparse.Namespace) -> int:
    from logs.verify import verify

    doc = verify(args.FILE)
    checked = doc["checked"]
    head = "OK" if doc["ok"] else f"{sum(doc['problem_counts'].values())} PROBLEM(S)"
    lines = [
        f"{doc['path']}: {head} ({checked['crcs']} CRCs, {checked['messages']} messages, {checked['cycles']} cycles)"
    ]
    lines += [f"  [{p['check']}] {p['problem']}" for p in doc["problems"]]
    shown = len(doc["problems"])
    total = sum(doc["problem_counts"].values())
    if total > shown:
        lines.append(f"  … and {total - shown} more ({_fmt(doc['problem_counts'])})")
    _emit(args, doc, "\n".join(lines))
    return 0 if doc["ok"] else 1


def _recover(args: argparse.Namespace) -> int:
    from logs.recover import recover

    doc = recover(args.IN, args.OUT)
    lines = [
        f"{doc['target']}: {doc['cycles']} cycles kept, {doc['messages_kept']} messages kept, "
        f"{doc['messages_dropped']} dropped"
        + (f" (source not finished: {doc['reason']})" if doc["reason"] else " (source was finished)")
    ]
    if doc["lost_cycles"]:
        lines.append(f"  lost cycles: {_fmt(doc['lost_cycles'])}")
    lines += [f"  stepped over {damage}" for damage in doc["damage"]]
    if doc["result_lost"]:
        lines.append("  the run's result record was lost: the new one says the log was recovered")
    if doc["attachments_lost"]:
        lines.append(f"  damaged attachments left out: {', '.join(doc['attachments_lost'])}")
    lines.append("  something was lost (exit 1)" if doc["lost"] else "  nothing was lost")
    _emit(args, doc, "\n".join(lines))
    return 1 if doc["lost"] else 0

