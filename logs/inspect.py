"""What ``bench logs info|cycles|show|export|compare`` report, as plain data.

Each function takes an open :class:`~logs.reader.RunReader` and returns dictionaries and
lists ready for ``--json``; :mod:`logs.cli` only formats them. ``info`` and ``cycles`` read
the summary, the metadata and the ``/bench/cycle`` messages only, never the samples.
"""

from __future__ import annotations

import csv
import tomllib
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import BadValue
from drivers.profile import RigProfile
from logs.reader import RunReader, columns
from logs.schema import PROFILE_SUFFIX, TOPIC_EVENT, TOPIC_SAMPLE, TOPIC_TRACE

SERIES = ("command", "response", "error")
"""The per-axis series of samples and traces."""


def damage(reader: RunReader) -> list[str]:
    """What is damaged in the log, in words (empty for a sound one; a file merely cut short by
    a killed run is unfinished, not damaged). Reads every chunk once (:meth:`RunReader.check`)."""
    found = [f"the file starts with an {reader.header_problem}"] if reader.header_problem else []
    if reader.summary_problem:
        found.append(f"the file has a footer but {reader.summary_problem}; it was read by a linear scan")
    found += [d.describe() for d in reader.check()]
    return found


def info(reader: RunReader) -> dict[str, Any]:
    """Run metadata, topics with message counts, duration, result and damage of one log.

    A finished file's counts are its summary's: what was written, damaged chunks included.
    """
    damaged = damage(reader)
    counts = reader.counts()
    span = reader.time_range_ns()
    start_ns = reader.start_ns if reader.start_ns is not None else (span[0] if span else None)
    return {
        "path": str(reader.path),
        "size_bytes": reader.size,
        "finished": reader.finished,
        "unfinished_reason": None if reader.finished else (reader.summary_problem or reader.scan_stop),
        "damage": damaged,
        "library": reader.header.library,
        "run": reader.run,
        "result": reader.result,
        "start": _iso(start_ns) if start_ns is not None else None,
        "duration_s": (span[1] - start_ns) / 1e9 if span and start_ns is not None else 0.0,
        "messages": sum(counts.values()),
        "topics": {
            reader.channels[cid].topic: {
                "count": counts.get(reader.channels[cid].topic, 0),
                "schema": reader.schemas[reader.channels[cid].schema_id].name
                if reader.channels[cid].schema_id in reader.schemas
                else None,
            }
            for cid in sorted(reader.channels)
        },
        "attachments": [{"name": a.name, "media_type": a.media_type, "size_bytes": a.size} for a in reader.attachments],
    }


def _iso(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")


def cycles(reader: RunReader) -> list[dict[str, Any]]:
    """One row per cycle: the per-cycle summary as logged, faults included."""
    return reader.cycles()


def _cycle(reader: RunReader, number: int) -> dict[str, Any]:
    summaries = reader.cycles()
    for summary in summaries:
        if summary.get("cycle") == number:
            return summary
    logged = [s.get("cycle") for s in summaries]
    expected = f"a logged cycle: {logged[0]}..{logged[-1]}" if logged else "a logged cycle (this log has none)"
    raise BadValue("--cycle", number, expected)


def axis_names(reader: RunReader, count: int) -> list[str]:
    """Names of a run's ``count`` axes: its rig profile's DACs, from the profile attached to
    the log (``NAME.profile.toml``); ``axis 0``, ``axis 1``… for a log without one."""
    for ref in reader.attachments:
        if ref.name.endswith(PROFILE_SUFFIX):
            try:
                profile = RigProfile.from_mapping(tomllib.loads(bytes(reader.attachment(ref).data).decode()), ref.name)
            except (BadValue, tomllib.TOMLDecodeError, UnicodeDecodeError):
                break  # an unreadable profile costs the names only
            names = [dac.name for dac, _ in profile.axes]
            if len(names) == count:
                return names
    return [f"axis {i}" for i in range(count)]


def cycle_series(reader: RunReader, number: int) -> dict[str, np.ndarray]:
    """The per-axis arrays of one cycle, shape (axes, ticks), from its trace or its samples.

    Returns whichever of ``command``, ``response``, ``error`` were logged (without a
    logged error it is ``command − response``, the tracking error of ``play``), and ``t``
    (s, one per tick) when the series come from the samples; a trace is indexed by tick.

    Raises:
        BadValue: no such cycle.
    """
    _cycle(reader, number)
    traces = [m for m in reader.messages(TOPIC_TRACE) if m.get("cycle") == number]
    out: dict[str, np.ndarray] = {}
    if traces:
        for name in SERIES:
            if name in traces[-1]:
                out[name] = np.asarray(traces[-1][name], dtype=float)
    else:
        table = reader.samples(cycle=number)
        for name in SERIES:
            if name in table and table[name].ndim == 2:
                out[name] = table[name].T.astype(float)
        if "t" in table:
            out["t"] = table["t"]
    if "error" not in out and "command" in out and out["command"].shape == out.get("response", np.empty(0)).shape:
        out["error"] = out["command"] - out["response"]
    return out


def _stats(series: np.ndarray) -> dict[str, list[float]]:
    return {
        "min": series.min(axis=1).tolist(),
        "max": series.max(axis=1).tolist(),
        "mean": series.mean(axis=1).tolist(),
        "rms": np.sqrt((series**2).mean(axis=1)).tolist(),
        "peak_abs": np.abs(series).max(axis=1).tolist(),
    }


def show(reader: RunReader, number: int) -> dict[str, Any]:
    """One cycle: its summary, per-axis statistics of its series, and its events.

    Raises:
        BadValue: no such cycle.
    """
    summary = _cycle(reader, number)
    series = cycle_series(reader, number)
    return {
        "cycle": number,
        "summary": summary,
        "ticks_logged": max((v.shape[-1] for k, v in series.items() if k != "t"), default=0),
        "series": {name: _stats(values) for name, values in series.items() if name != "t" and values.size},
        "events": [e for e in reader.messages(TOPIC_EVENT) if _event_cycle(e) == number],
    }


def _event_cycle(event: dict[str, Any]) -> Any:
    # The runner files a fault's cycle under ``data``; other events carry it at the top.
    data = event.get("data")
    return event.get("cycle", data.get("cycle") if isinstance(data, dict) else None)


def export(reader: RunReader, fmt: str, out_dir: str | Path) -> list[str]:
    """Write samples, cycles and traces as CSV files or one ``.npz``; returns the paths.

    CSV: ``samples.csv``, ``cycles.csv`` (arrays flattened to ``name[i]``, faults to
    ``faults.kind``) and ``traces.csv`` (one row per cycle and tick). NPZ: ``run.npz`` with
    ``samples_<field>``, ``cycles_<field>`` and ``trace_<cycle>_<series>`` arrays.

    Args:
        fmt: ``"csv"`` or ``"npz"``.
        out_dir: the directory to write into (created).

    Raises:
        BadValue: an unknown format, or ``out_dir`` is an existing file.
    """
    if fmt not in ("csv", "npz"):
        raise BadValue("--format", fmt, "csv or npz")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BadValue("--out", str(out), "a directory to write into (this is a file)")
    out.mkdir(parents=True, exist_ok=True)
    samples = reader.messages(TOPIC_SAMPLE)
    cycle_rows = reader.cycles()
    traces = reader.messages(TOPIC_TRACE)
    if fmt == "npz":
        arrays = {f"samples_{k}": v for k, v in columns(samples).items() if v.dtype != object}
        arrays.update({f"cycles_{k}": v for k, v in columns(cycle_rows).items()})
        for trace in traces:
            for name in SERIES:
                if name in trace:
                    arrays[f"trace_{trace.get('cycle')}_{name}"] = np.asarray(trace[name], dtype=float)
        path = out / "run.npz"
        np.savez(path, **{k: v.astype(str) if v.dtype == object else v for k, v in arrays.items()})
        return [str(path)]
    written = [_write_csv(out / "samples.csv", [_flatten(s) for s in samples])]
    written.append(_write_csv(out / "cycles.csv", [_flatten(c) for c in cycle_rows]))
    trace_rows = []
    for trace in traces:
        arrays = {name: np.asarray(trace[name], dtype=float) for name in SERIES if name in trace}
        ticks = max((a.shape[-1] for a in arrays.values()), default=0)
        for index in range(ticks):
            row: dict[str, Any] = {"cycle": trace.get("cycle"), "index": index}
            for name, values in arrays.items():
                row.update({f"{name}[{axis}]": repr(float(v)) for axis, v in enumerate(values[:, index])})
            trace_rows.append(row)
    written.append(_write_csv(out / "traces.csv", trace_rows))
    return written


def _flatten(message: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {}
    for key, value in message.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            row.update(_flatten(value, f"{name}."))
        elif isinstance(value, list) and all(isinstance(v, (int, float)) for v in value):
            row.update({f"{name}[{i}]": v for i, v in enumerate(value)})
        elif isinstance(value, float):
            row[name] = repr(value)  # shortest text that reads back to the same float
        elif not isinstance(value, list):
            row[name] = value
    return row


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> str:
    fields: dict[str, None] = {}
    for row in rows:
        fields.update(dict.fromkeys(row))
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(fields), restval="")
        writer.writeheader()
        writer.writerows(rows)
    return str(path)


def _errors(summary: dict[str, Any]) -> dict[str, Any]:
    return {k: summary.get(k) for k in ("verdict", "peak_error", "mean_error") if k in summary}


def compare(a: RunReader, b: RunReader) -> dict[str, Any]:
    """Two runs side by side: differing run metadata, each cycle's errors, and overall.

    ``change`` per cycle is B − A of the per-axis ``peak_error`` and ``mean_error``.
    """
    run_a, run_b = a.run, b.run
    keys = [k for k in dict.fromkeys([*run_a, *run_b]) if k != "start_ns" and run_a.get(k) != run_b.get(k)]
    cycles_a = {c.get("cycle"): c for c in a.cycles()}
    cycles_b = {c.get("cycle"): c for c in b.cycles()}
    rows = []
    for number in sorted(set(cycles_a) | set(cycles_b), key=lambda n: (n is None, n)):
        ca, cb = cycles_a.get(number), cycles_b.get(number)
        row: dict[str, Any] = {"cycle": number, "a": _errors(ca) if ca else None, "b": _errors(cb) if cb else None}
        if ca and cb:
            row["change"] = {
                key: (np.asarray(cb[key], dtype=float) - np.asarray(ca[key], dtype=float)).tolist()
                for key in ("peak_error", "mean_error")
                if key in ca and key in cb and np.shape(ca[key]) == np.shape(cb[key])
            }
        rows.append(row)
    return {
        "a": str(a.path),
        "b": str(b.path),
        "run_differences": {k: {"a": run_a.get(k), "b": run_b.get(k)} for k in keys},
        "cycles": rows,
        "overall": {"a": _overall(a, cycles_a), "b": _overall(b, cycles_b)},
    }


def _overall(reader: RunReader, by_number: dict[Any, dict[str, Any]]) -> dict[str, Any]:
    ordered = [by_number[n] for n in sorted(n for n in by_number if isinstance(n, int))]
    peaks = [max(c["peak_error"]) for c in ordered if c.get("peak_error")]
    return {
        "cycles": len(ordered),
        "samples": reader.counts().get(TOPIC_SAMPLE, 0),
        "verdict": (reader.result or {}).get("verdict"),
        "finished": reader.finished,
        "first": _errors(ordered[0]) if ordered else None,
        "last": _errors(ordered[-1]) if ordered else None,
        "best_cycle": ordered[int(np.argmin(peaks))]["cycle"] if peaks and len(peaks) == len(ordered) else None,
    }

