"""What ``bench logs info|cycles|show|export|compare`` report, as plain data.

Each function takes an open :class:`~logs.reader.RunReader` and returns dictionaries and
lists ready for ``--json``; :mod:`logs.cli` only formats them. ``info`` and ``cycles`` read
the summary, the metadata and the ``/bench/cycle`` messages only, never the samples.
"""

from __future__ import annotations

import csv
import tomllib
from collections import defaultdict
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import BadValue
from drivers.profile import Calibration, RigProfile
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


def cycle_summary(reader: RunReader, number: int) -> dict[str, Any]:
    """Cycle ``number``'s ``/bench/cycle`` summary.

    Raises:
        BadValue: the log has no such cycle.
    """
    summaries = reader.cycles()
    for summary in summaries:
        if summary.get("cycle") == number:
            return summary
    logged = [s.get("cycle") for s in summaries]
    expected = f"a logged cycle: {logged[0]}..{logged[-1]}" if logged else "a logged cycle (this log has none)"
    raise BadValue("--cycle", number, expected)


@dataclass(frozen=True)
class Axis:
    """One axis of a run and how its codes read in engineering units.

    From the rig profile attached to the log (``NAME.profile.toml``): the DAC's calibration
    for commands (and for differences on the command scale, the runner's error), the feedback
    ADC's for responses. Without a profile every unit is ``codes``.
    """

    name: str
    command_unit: str
    response_unit: str
    command_cal: Calibration | None = None
    response_cal: Calibration | None = None

    def command(self, codes: np.ndarray) -> np.ndarray:
        """DAC codes as command values (codes without a profile)."""
        return codes if self.command_cal is None else self.command_cal.to_value(codes)

    def response(self, codes: np.ndarray) -> np.ndarray:
        """Feedback ADC codes as response values."""
        return codes if self.response_cal is None else self.response_cal.to_value(codes)

    def difference(self, codes: np.ndarray) -> np.ndarray:
        """A difference of codes on the command scale (an error) in command units."""
        return codes if self.command_cal is None else codes * self.command_cal.slope


def _profile(reader: RunReader) -> RigProfile | None:
    for ref in reader.attachments:
        if ref.name.endswith(PROFILE_SUFFIX):
            try:
                return RigProfile.from_mapping(tomllib.loads(bytes(reader.attachment(ref).data).decode()), ref.name)
            except (BadValue, tomllib.TOMLDecodeError, UnicodeDecodeError):
                return None  # an unreadable profile costs the names and units only
    return None


def axes(reader: RunReader, count: int) -> list[Axis]:
    """The run's ``count`` axes: its rig profile's DAC → feedback pairs, with their units,
    when the log has a profile with that many axes; ``axis 0``, ``axis 1``… in codes otherwise."""
    profile = _profile(reader)
    if profile is not None and len(profile.axes) == count:
        return [Axis(dac.name, dac.unit or "value", adc.unit or "value", dac.cal, adc.cal) for dac, adc in profile.axes]
    return [Axis(f"axis {i}", "codes", "codes") for i in range(count)]


def axis_names(reader: RunReader, count: int) -> list[str]:
    """Names of a run's ``count`` axes (see :func:`axes`)."""
    return [axis.name for axis in axes(reader, count)]


@dataclass
class CycleSeries:
    """One cycle's (or a whole run's) series, per axis, with time in seconds.

    ``command`` and ``response`` are codes, shape (axes, ticks), at ``t``. ``error`` (codes on
    the command scale, at ``error_t``) is the procedure's logged tracking error, or
    ``command − response`` for a procedure that plays its command as the reference (no trace,
    a ``peak_error`` in its summary: play, speed-up); None where the log defines none
    (identify's open-loop test, a sweep's sine response). ``reference`` and
    ``reference_error`` are in engineering units (``reference_unit``) for a closed loop whose
    trace logs its reference (selftune: ``r``, ``r − y``).
    """

    t: np.ndarray
    command: np.ndarray
    response: np.ndarray
    error: np.ndarray | None = None
    error_t: np.ndarray | None = None
    reference: np.ndarray | None = None
    reference_error: np.ndarray | None = None
    reference_t: np.ndarray | None = None
    reference_unit: str = ""

    @property
    def ticks(self) -> int:
        """Samples in the series."""
        return int(self.t.size)


def _by_cycle(messages: list[dict[str, Any]]) -> dict[Any, list[dict[str, Any]]]:
    out: dict[Any, list[dict[str, Any]]] = defaultdict(list)
    for message in messages:
        out[message.get("cycle")].append(message)
    return out


def _one_cycle(samples: list[dict[str, Any]], traces: list[dict[str, Any]], summary: dict[str, Any],
               interval_s: float) -> CycleSeries | None:
    table = columns(samples)
    if "t" not in table or table.get("command", np.empty(0)).ndim != 2 or table.get("response", np.empty(0)).ndim != 2:
        return None
    t = table["t"].astype(float)
    command, response = table["command"].T.astype(float), table["response"].T.astype(float)
    out = CycleSeries(t, command, response)

    def times(length: int) -> np.ndarray:
        # A trace is indexed by tick in the cycle. One shorter than the samples covers the
        # cycle's last ones (mracs leaves out its lead-in); a longer one (samples lost) runs
        # on at the tick interval.
        return t[t.size - length :] if length <= t.size else t[0] + np.arange(length) * interval_s

    trace = traces[-1] if traces else None
    if trace is not None and isinstance(trace.get("error"), list):
        error = np.asarray(trace["error"], dtype=float)
        if error.ndim == 2 and error.shape[0] == command.shape[0]:
            out.error, out.error_t = error, times(error.shape[1])
    elif trace is None and "peak_error" in summary and command.shape == response.shape:
        # A procedure that measures its tracking error (peak_error) without logging it plays
        # its command as the reference (play, speed-up).
        out.error, out.error_t = command - response, t
    if trace is not None and isinstance(trace.get("r"), list) and isinstance(trace.get("y"), list):
        r, y = np.asarray(trace["r"], dtype=float), np.asarray(trace["y"], dtype=float)
        if r.ndim == 1 and r.shape == y.shape and command.shape[0] == 1:
            out.reference, out.reference_error = r[None], (r - y)[None]
            out.reference_t, out.reference_unit = times(r.size), str(trace.get("unit", ""))
    return out


def run_series(reader: RunReader, cycle: int | None = None) -> CycleSeries:
    """The series of one cycle, or of the whole run (cycles joined, a NaN between them so a
    plot does not draw across a cycle boundary), from the samples and the traces.

    Raises:
        BadValue: no such cycle, or a log with no samples to draw.
    """
    if cycle is not None:
        cycle_summary(reader, cycle)
    samples = _by_cycle(reader.messages(TOPIC_SAMPLE))
    traces = _by_cycle(reader.messages(TOPIC_TRACE))
    interval = reader.run.get("interval_s")
    interval_s = float(interval) if isinstance(interval, (int, float)) and interval > 0 else 0.0
    numbers = [cycle] if cycle is not None else sorted(n for n in samples if isinstance(n, int))
    summaries = {c.get("cycle"): c for c in reader.cycles()}
    parts = [part for n in numbers
             if (part := _one_cycle(samples.get(n, []), traces.get(n, []), summaries.get(n, {}), interval_s))]
    if not parts:
        where = f"cycle {cycle}" if cycle is not None else str(reader.path)
        raise BadValue(f"{where} samples", "none logged", "a cycle with /bench/sample command and response")
    if len(parts) == 1:
        return parts[0]
    return CycleSeries(
        *(_joined([getattr(p, name) for p in parts]) for name in ("t", "command", "response")),
        *(_joined([getattr(p, name) for p in parts], optional=True)
          for name in ("error", "error_t", "reference", "reference_error", "reference_t")),
        reference_unit=parts[0].reference_unit,
    )


def _joined(arrays: list[np.ndarray | None], optional: bool = False) -> Any:
    """Arrays along their last axis with a NaN column between them (None if any is None)."""
    if any(a is None for a in arrays):
        if optional:
            return None
    gap = np.full(arrays[0].shape[:-1] + (1,), np.nan)
    pieces: list[np.ndarray] = []
    for a in arrays:
        pieces += [a, gap]
    return np.concatenate(pieces[:-1], axis=-1)


def cycle_series(reader: RunReader, number: int) -> dict[str, np.ndarray]:
    """The per-axis arrays of one cycle in codes, shape (axes, ticks): ``command``,
    ``response`` and (where the log defines one, see :class:`CycleSeries`) ``error``, and
    ``t`` (s, one per sample).

    Raises:
        BadValue: no such cycle, or none of its samples logged.
    """
    series = run_series(reader, number)
    out = {"t": series.t, "command": series.command, "response": series.response}
    if series.error is not None:
        out["error"] = series.error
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
    summary = cycle_summary(reader, number)
    try:
        series = cycle_series(reader, number)
    except BadValue:  # a cycle with no samples (all lost): its summary and events still tell
        series = {"t": np.empty(0)}
    return {
        "cycle": number,
        "summary": summary,
        "ticks_logged": int(series["t"].size),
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
        out_dir: the directory to write into (created; the folder it is in must exist).

    Raises:
        BadValue: an unknown format, ``out_dir`` is an existing file, or its folder does not exist.
    """
    if fmt not in ("csv", "npz"):
        raise BadValue("--format", fmt, "csv or npz")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise BadValue("--out", str(out), "a directory to write into (this is a file)")
    if not out.parent.is_dir():  # a typo must not grow directory trees
        raise BadValue("--out", str(out), f"a directory in an existing folder ({out.parent} does not exist)")
    out.mkdir(exist_ok=True)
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
    """Two runs side by side: what differs in their run metadata and results, each cycle's
    errors, and overall.

    ``run_differences`` and ``result_differences`` map a dotted key (``parameters.gain``) to
    ``{"a", "b"}`` for each value that differs (a side without the key has None); nested
    tables are compared key by key, so one changed parameter is one entry. The start time and
    the output path, which differ between any two runs, are left out. ``change`` per cycle is
    B − A of the per-axis ``peak_error`` and ``mean_error``.
    """
    run_a, run_b = a.run, b.run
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
        "run_differences": _differences(run_a, run_b, skip={"start_ns", "parameters.out"}),
        "result_differences": _differences(a.result or {}, b.result or {}),
        "cycles": rows,
        "overall": {"a": _overall(a, cycles_a), "b": _overall(b, cycles_b)},
    }


def _differences(a: dict[str, Any], b: dict[str, Any], prefix: str = "",
                 skip: frozenset[str] | set[str] = frozenset()) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for key in dict.fromkeys([*a, *b]):
        name = f"{prefix}{key}"
        if name in skip:
            continue
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out.update(_differences(va, vb, f"{name}.", skip))
        elif va != vb:
            out[name] = {"a": va, "b": vb}
    return out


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

