"""``bench logs plot``: headless PNG figures of a run log (matplotlib, Agg backend).

Kinds:

- ``command``, ``response``, ``error`` (any comma-separated mix; the default is all three):
  one row per axis, command and response (and a closed loop's reference) on the left, the
  error on its own axis on the right — for one cycle or the whole run;
- ``convergence``: per-cycle peak and mean error, one panel per axis (a learning run);
- ``sp``: the speed-up's duration and SP1..SP6 per cycle (Vernon ch. 8.5.4);
- ``model``: the parameter estimates over time and the covariance trace (identify, selftune).

Values are in engineering units from the rig profile attached to the log (rad, m, µm …),
codes for a log without one; time is in seconds on the bench's tick clock. Each figure's
title names the run, its procedure and rig, the cycle and the verdict.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # headless: never needs a display, safe in CI and worker threads

import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from drivers.errors import BadValue  # noqa: E402
from logs.inspect import SERIES, Axis, CycleSeries, axes, cycle_summary, run_series  # noqa: E402
from logs.reader import RunReader  # noqa: E402
from logs.schema import TOPIC_MODEL  # noqa: E402

KINDS = (*SERIES, "convergence", "sp", "model")
"""Every value ``--what`` accepts (series may be combined with commas)."""

_DPI = 90


def plot(reader: RunReader, out: str | Path, what: str = "command,response,error", cycle: int | None = None,
         window: tuple[float, float] | None = None) -> str:
    """Draw one figure of ``reader`` (see :func:`draw`) into the PNG ``out``; returns its path.

    Raises:
        BadValue: as :func:`draw`, or ``out`` is a directory or in a directory that does not exist.
    """
    path = Path(out)
    if path.is_dir():
        raise BadValue("--out", str(path), "a PNG file to write (this is a directory)")
    if not path.parent.is_dir():
        raise BadValue("--out", str(path), "a file in an existing directory")
    draw(reader, what, cycle, window).savefig(path, format="png")
    return str(path)


def draw(reader: RunReader, what: str = "command,response,error", cycle: int | None = None,
         window: tuple[float, float] | None = None) -> Figure:
    """One figure of ``reader``, titled.

    Args:
        what: ``command``/``response``/``error`` (comma-separated), ``convergence``, ``sp``
            or ``model``.
        cycle: the cycle for the series plots (all samples when None).
        window: only ``(t0, t1)``, s, of the series plots (a PRBS record of thousands of
            samples is a solid band otherwise).

    Raises:
        BadValue: an unknown kind, a missing cycle, or a log without what the kind needs.
    """
    kinds = [k.strip() for k in what.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in KINDS]
    if not kinds or unknown:
        expected = f"a comma-separated mix of {', '.join(SERIES)}, or one of convergence, sp, model"
        raise BadValue("--what", what, expected)
    if len(kinds) > 1 and not set(kinds) <= set(SERIES):
        raise BadValue("--what", what, "convergence, sp and model on their own")
    if window is not None and not set(kinds) <= set(SERIES):
        raise BadValue("--time", f"{window[0]:g}:{window[1]:g}",
                       "a window of the command, response or error plots only")
    if kinds[0] == "convergence":
        figure, subject = _convergence(reader), "error per cycle"
    elif kinds[0] == "sp":
        figure, subject = _sp(reader), "speed-up per cycle"
    elif kinds[0] == "model":
        figure, subject = _model(reader), "model estimate"
    else:
        figure, drawn = _series(reader, kinds, cycle, window)
        subject = ", ".join(drawn) + (f", t {window[0]:g}..{window[1]:g} s" if window else "")
    figure.suptitle(_title(reader, subject, cycle))
    return figure


def _title(reader: RunReader, subject: str, cycle: int | None) -> str:
    run = reader.run
    who = f"{run.get('procedure', '?')} on {run.get('rig', '?')}"
    if cycle is not None:
        verdict = cycle_summary(reader, cycle).get("verdict", "?")
        when = f"cycle {cycle} ({verdict})"
    else:
        verdict = (reader.result or {}).get("verdict", "no result: unfinished")
        when = f"whole run ({verdict})"
    return f"{reader.path.name}: {who}, {when}: {subject}"


def _figure(rows: int, cols: int = 1, width: float = 10.0, row_height: float = 2.4) -> Figure:
    return Figure(figsize=(width, 0.9 + row_height * rows), dpi=_DPI, layout="constrained")


def _series(reader: RunReader, kinds: list[str], cycle: int | None,
            window: tuple[float, float] | None = None) -> tuple[Figure, list[str]]:
    """The series figure and the kinds drawn (``error`` only where the log defines one)."""
    data = run_series(reader, cycle)
    if window is not None:
        data = _within(data, window)
    has_error = data.error is not None or data.reference_error is not None
    if "error" in kinds and not has_error and kinds == ["error"]:
        raise BadValue("--what", "error", "series this log has: command, response (its procedure logs no error)")
    left = [k for k in kinds if k in ("command", "response")]
    right = "error" in kinds and has_error
    count = data.command.shape[0]
    axis_list = axes(reader, count)
    cols = int(bool(left)) + int(right)
    figure = _figure(count, cols, width=12.0 if cols == 2 else 10.0)
    panels = figure.subplots(count, cols, sharex=True, squeeze=False)
    for row, axis in enumerate(axis_list):
        col = 0
        if left:
            _draw_signals(panels[row, col], data, row, axis, left)
            col += 1
        if right:
            _draw_error(panels[row, col], data, row, axis)
    for panel in panels[-1]:
        panel.set_xlabel("t, s")
    return figure, [*left, *(["error"] if right else [])]


def _within(data: CycleSeries, window: tuple[float, float]) -> CycleSeries:
    """The part of ``data`` with ``t0 <= t <= t1``.

    Raises:
        BadValue: no sample falls in the window.
    """
    t0, t1 = window

    def cut(t: np.ndarray | None, *series: np.ndarray | None) -> list[Any]:
        if t is None:
            return [None] * (1 + len(series))
        keep = (t >= t0) & (t <= t1)
        return [t[keep], *(None if x is None else x[..., keep] for x in series)]

    keep = (data.t >= t0) & (data.t <= t1)
    if not keep.any():
        span = f"{np.nanmin(data.t):g}..{np.nanmax(data.t):g} s"
        raise BadValue("--time", f"{t0:g}:{t1:g}", f"a window that holds samples (these run {span})")
    t, command, response = cut(data.t, data.command, data.response)
    error_t, error = cut(data.error_t, data.error)
    reference_t, reference, reference_error = cut(data.reference_t, data.reference, data.reference_error)
    return CycleSeries(t, command, response, error, error_t, reference, reference_error, reference_t,
                       data.reference_unit)


def _draw_signals(panel: Any, data: Any, row: int, axis: Axis, kinds: list[str]) -> None:
    if "command" in kinds:  # a DAC holds its code until the next tick: drawn as steps
        panel.plot(data.t, axis.command(data.command[row]), label="command", linewidth=1.0, drawstyle="steps-post")
    if "response" in kinds:
        panel.plot(data.t, axis.response(data.response[row]), label="response", linewidth=1.0)
    if data.reference is not None and "response" in kinds:
        panel.plot(data.reference_t, data.reference[row], label="reference", linewidth=1.0, linestyle="--")
    units = {axis.command_unit if "command" in kinds else None, axis.response_unit if "response" in kinds else None}
    units.discard(None)
    panel.set_ylabel(f"{axis.name}, {' / '.join(sorted(units))}")
    panel.grid(True, alpha=0.3)
    _legend(panel, loc="upper right", fontsize="small")


def _draw_error(panel: Any, data: Any, row: int, axis: Axis) -> None:
    if data.reference_error is not None:
        panel.plot(data.reference_t, data.reference_error[row], color="C3", linewidth=1.0, label="reference − response")
        unit = data.reference_unit or axis.response_unit
    else:
        panel.plot(data.error_t, axis.difference(data.error[row]), color="C3", linewidth=1.0, label="error")
        unit = axis.command_unit
    panel.axhline(0.0, color="grey", linewidth=0.6)
    panel.set_ylabel(f"{axis.name} error, {unit}")
    panel.grid(True, alpha=0.3)
    _legend(panel, loc="upper right", fontsize="small")


def _legend(panel: Any, **options: Any) -> None:
    """A legend for a panel that has labelled lines (a log may give a panel none)."""
    if panel.get_legend_handles_labels()[0]:
        panel.legend(**options)


def _per_cycle(reader: RunReader, keys: tuple[str, ...]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Cycle numbers and, per key found in any cycle, its values (cycle × item; NaN where absent).

    Keys match either case (procedures log ``sp1``; older logs ``SP1``).
    """
    rows = [c for c in reader.cycles() if isinstance(c.get("cycle"), int)]
    found: dict[str, np.ndarray] = {}
    for key in keys:
        values = [_lookup(c, key) for c in rows]
        present = [np.atleast_1d(np.asarray(v, dtype=float)) for v in values if v is not None]
        if not present:
            continue
        width = max(p.size for p in present)
        table = np.full((len(rows), width), np.nan)
        for i, value in enumerate(values):
            if value is not None:
                item = np.atleast_1d(np.asarray(value, dtype=float))
                table[i, : item.size] = item
        found[key] = table
    return np.asarray([c["cycle"] for c in rows]), found


def _lookup(summary: dict[str, Any], key: str) -> Any:
    value = summary.get(key, summary.get(key.upper()))
    if isinstance(value, list):
        value = [np.nan if v is None else v for v in value]
    return value if isinstance(value, (int, float, list)) and not isinstance(value, bool) else None


def _convergence(reader: RunReader) -> Figure:
    numbers, found = _per_cycle(reader, ("peak_error", "mean_error"))
    if not found:
        raise BadValue("--what convergence", str(reader.path), "a log whose cycles record peak_error or mean_error")
    count = max(values.shape[1] for values in found.values())
    axis_list = axes(reader, count)
    bounds = np.atleast_1d(np.asarray((reader.result or {}).get("bounds") or [], dtype=float))
    figure = _figure(count, row_height=2.2)
    panels = figure.subplots(count, 1, sharex=True, squeeze=False)[:, 0]
    for j, (panel, axis) in enumerate(zip(panels, axis_list)):
        for key, values in found.items():
            if j < values.shape[1]:
                panel.plot(numbers, np.abs(axis.difference(values[:, j])), marker="o", label=key.replace("_", " "))
        if j < bounds.size and bounds[j] > 0:
            panel.axhline(abs(float(axis.difference(bounds[j]))), color="grey", linestyle="--",
                          label="error bound (tested at each datum point)")
        panel.set_ylabel(f"{axis.name} |error|, {axis.command_unit}")
        if all(np.all(np.abs(v[:, j][np.isfinite(v[:, j])]) > 0) for v in found.values() if j < v.shape[1]):
            panel.set_yscale("log")
        panel.grid(True, which="both", alpha=0.3)
        _legend(panel, loc="upper right", fontsize="small")
    panels[-1].set_xlabel("cycle")
    panels[-1].xaxis.set_major_locator(MaxNLocator(integer=True))
    return figure


def _sp(reader: RunReader) -> Figure:
    numbers, found = _per_cycle(reader, ("duration_s", "duration", *(f"sp{i}" for i in range(1, 7))))
    if not any(key.startswith("sp") for key in found):
        raise BadValue("--what sp", str(reader.path), "a speed-up log (its cycles record sp1..sp6)")
    count = max(values.shape[1] for key, values in found.items() if key in ("sp1", "sp2")) if (
        "sp1" in found or "sp2" in found) else 1
    axis_list = axes(reader, count)
    figure = _figure(4, row_height=2.0)
    top, middle, ratios, shape = figure.subplots(4, 1, sharex=True)
    duration = found.get("duration_s", found.get("duration"))
    if duration is not None:
        top.plot(numbers, duration[:, 0], marker="o", color="k")
    result = reader.result or {}
    chosen = result.get("chosen_duration")
    if isinstance(chosen, (int, float)):
        top.axhline(chosen, color="C2", linestyle="--", label=f"chosen {chosen:g} s ({result.get('stop_reason', '?')})")
        _legend(top, loc="upper right", fontsize="small")
    top.set_ylabel("duration, s")
    top.set_title("segment duration", fontsize="medium", loc="left")
    for key, style in (("sp1", "-"), ("sp2", "--")):
        if key in found:
            for j, axis in enumerate(axis_list[: found[key].shape[1]]):
                middle.plot(numbers, np.abs(axis.difference(found[key][:, j])), marker="o", linestyle=style,
                            color=f"C{j}", label=f"{key.upper()} {axis.name}, {axis.command_unit}")
    middle.set_ylabel("|error|")
    middle.set_title("SP1 peak (solid) and SP2 mean (dashed) tracking error", fontsize="medium", loc="left")
    for key, panel in (("sp3", ratios), ("sp4", ratios), ("sp5", ratios), ("sp6", shape)):
        if key not in found:
            continue
        values = found[key]
        for j in range(values.shape[1]):
            per_axis = values.shape[1] > 1
            name = f"{key.upper()} {axis_list[j].name}" if per_axis and j < len(axis_list) else key.upper()
            panel.plot(numbers, values[:, j], marker={"sp3": "o", "sp4": "s", "sp5": "^", "sp6": "D"}[key],
                       linestyle=":" if key == "sp3" else "-", color=f"C{j}" if per_axis else "k", label=name)
    ratios.set_ylabel("ratio")
    ratios.set_title("SP3 (per axis, from cycle 1), SP4 (running mean, from cycle 2), SP5 (all axes)",
                     fontsize="medium", loc="left")
    shape.set_ylabel("ratio")
    shape.set_title("SP6 velocity shape factor (1: the response keeps the law's shape)", fontsize="medium", loc="left")
    for panel in (top, middle, ratios, shape):
        panel.grid(True, alpha=0.3)
    for panel in (ratios, shape):
        panel.axhline(1.0, color="grey", linewidth=0.6)
    for panel in (middle, ratios, shape):
        _legend(panel, loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="x-small")
    shape.set_xlabel("cycle")
    shape.xaxis.set_major_locator(MaxNLocator(integer=True))
    return figure


def _model(reader: RunReader) -> Figure:
    models = [m for m in reader.messages(TOPIC_MODEL) if isinstance(m.get("theta"), list)]
    if not models:
        raise BadValue("--what model", str(reader.path), "a log with /bench/model estimates")
    if len(models) == 1:
        return _coefficients(models[0])
    t = np.asarray([m["t"] for m in models], dtype=float)
    width = max(len(m["theta"]) for m in models)
    theta = np.full((len(models), width), np.nan)
    for row, m in enumerate(models):
        theta[row, : len(m["theta"])] = [np.nan if v is None else v for v in m["theta"]]
    p_trace = [m.get("p_trace") for m in models]
    has_p = all(isinstance(p, (int, float)) and p > 0 for p in p_trace)
    figure = _figure(2 if has_p else 1, row_height=2.8)
    panels = figure.subplots(2 if has_p else 1, 1, sharex=True, squeeze=False)[:, 0]
    names = _theta_names(models[-1], width, reader.run.get("parameters") or {})
    for i in range(width):
        panels[0].plot(t, theta[:, i], label=names[i], linewidth=1.0)
    panels[0].set_ylabel("estimate")
    panels[0].grid(True, alpha=0.3)
    _legend(panels[0], loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize="x-small")
    if has_p:
        panels[1].semilogy(t, p_trace, color="k")
        panels[1].set_ylabel("trace of covariance P")
        panels[1].grid(True, which="both", alpha=0.3)
    panels[-1].set_xlabel("t, s")
    return figure


def _theta_names(model: dict[str, Any], width: int, parameters: dict[str, Any]) -> list[str]:
    """``a1..``, ``b1..`` for an ARX estimate (θ = [a; b]) whose orders the message (``a``,
    ``b``) or the run's ``na``/``nb`` parameters give, else ``θ[i]``."""
    a, b = model.get("a"), model.get("b")
    na, nb = (len(a), len(b)) if isinstance(a, list) and isinstance(b, list) else (
        parameters.get("na"), parameters.get("nb"))
    if isinstance(na, int) and isinstance(nb, int) and na + nb == width:
        return [f"a{i + 1}" for i in range(na)] + [f"b{i + 1}" for i in range(nb)]
    return [f"θ[{i}]" for i in range(width)]


def _coefficients(model: dict[str, Any]) -> Figure:
    """A single estimate (identify's final model): its coefficients as bars."""
    theta = np.asarray([np.nan if v is None else v for v in model["theta"]], dtype=float)
    names = _theta_names(model, theta.size, {})
    figure = _figure(1, row_height=3.6)
    panel = figure.subplots()
    colours = ["C0" if name.startswith("a") else "C1" for name in names]
    panel.bar(names, theta, color=colours)
    panel.axhline(0.0, color="grey", linewidth=0.6)
    order = model.get("order")
    panel.set_title(f"estimate at t = {float(model.get('t', 0.0)):.2f} s" + (f", order {order}" if order else ""),
                    fontsize="medium", loc="left")
    panel.set_ylabel("coefficient")
    panel.grid(True, axis="y", alpha=0.3)
    return figure
