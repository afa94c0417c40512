"""``bench logs plot``: headless PNG figures of a run log (matplotlib, Agg backend).

Kinds: ``command``, ``response``, ``error`` (any comma-separated mix; one panel per axis,
for one cycle or the whole run), ``convergence`` (per-cycle peak and mean error, the
picture of a learning run), ``sp`` (SP1..SP6 per cycle) and ``model`` (the parameter
estimate and its covariance trace over time).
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
from logs.inspect import SERIES, axis_names, cycle_series  # noqa: E402
from logs.reader import RunReader  # noqa: E402
from logs.schema import TOPIC_MODEL  # noqa: E402

KINDS = (*SERIES, "convergence", "sp", "model")
"""Every value ``--what`` accepts (series may be combined with commas)."""


def plot(reader: RunReader, out: str | Path, what: str = "command,response,error", cycle: int | None = None) -> str:
    """Draw one figure of ``reader`` into the PNG ``out``; returns its path.

    Args:
        what: ``command``/``response``/``error`` (comma-separated), ``convergence``, ``sp``
            or ``model``.
        cycle: the cycle for the series plots (all samples when None).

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
    figure = Figure(figsize=(10, 6), dpi=100, layout="constrained")
    if kinds[0] == "convergence":
        _convergence(figure, reader)
    elif kinds[0] == "sp":
        _sp(figure, reader)
    elif kinds[0] == "model":
        _model(figure, reader)
    else:
        _series(figure, reader, kinds, cycle)
    figure.suptitle(f"{reader.path.name}: {what}" + (f", cycle {cycle}" if cycle is not None else ""))
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, format="png")
    return str(path)


def _series(figure: Figure, reader: RunReader, kinds: list[str], cycle: int | None) -> None:
    if cycle is not None:
        data = cycle_series(reader, cycle)
    else:
        table = reader.samples()
        data = {name: table[name].T.astype(float) for name in SERIES if name in table and table[name].ndim == 2}
        if "error" not in data and "command" in data and "response" in data:
            data["error"] = data["command"] - data["response"]
        if "t" in table:
            data["t"] = table["t"]
    available = [k for k in kinds if k in data]
    if not available:
        raise BadValue("--what", ",".join(kinds), f"series this log has: {', '.join(k for k in SERIES if k in data)}")
    axes_count = data[available[0]].shape[0]
    x = data.get("t")
    panels = figure.subplots(axes_count, 1, sharex=True, squeeze=False)[:, 0]
    names = axis_names(reader, axes_count)
    for axis, panel in enumerate(panels):
        for kind in available:
            values = data[kind][axis]
            panel.plot(x if x is not None and x.size == values.size else np.arange(values.size), values, label=kind)
        panel.set_ylabel(f"{names[axis]}, codes")
        panel.grid(True, alpha=0.3)
        panel.legend(loc="upper right")
    panels[-1].set_xlabel("t, s" if x is not None else "tick in cycle")


def _per_cycle(reader: RunReader, keys: tuple[str, ...]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    rows = [c for c in reader.cycles() if isinstance(c.get("cycle"), int)]
    found: dict[str, np.ndarray] = {}
    for key in keys:
        with_key = [c for c in rows if key in c]
        if with_key and len(with_key) == len(rows):
            values = np.asarray([c[key] for c in rows], dtype=float)
            found[key] = values.reshape(len(rows), -1)
    return np.asarray([c["cycle"] for c in rows]), found


def _convergence(figure: Figure, reader: RunReader) -> None:
    numbers, found = _per_cycle(reader, ("peak_error", "mean_error"))
    if not found:
        raise BadValue("--what convergence", str(reader.path), "a log whose cycles record peak_error or mean_error")
    panel = figure.subplots()
    names = axis_names(reader, max(values.shape[1] for values in found.values()))  # one parse of the profile
    for key, values in found.items():
        for axis in range(values.shape[1]):
            panel.plot(numbers, values[:, axis], marker="o", label=f"{key} {names[axis]}")
    panel.set_xlabel("cycle")
    panel.xaxis.set_major_locator(MaxNLocator(integer=True))
    panel.set_ylabel("error, codes")
    if all(np.all(v > 0) for v in found.values()):
        panel.set_yscale("log")
    panel.grid(True, which="both", alpha=0.3)
    panel.legend()


def _sp(figure: Figure, reader: RunReader) -> None:
    numbers, found = _per_cycle(reader, tuple(f"SP{i}" for i in range(1, 7)))
    if not found:
        raise BadValue("--what sp", str(reader.path), "a log whose cycles record SP1..SP6")
    panel = figure.subplots()
    names = axis_names(reader, max(values.shape[1] for values in found.values()))  # one parse of the profile
    for key, values in found.items():
        for axis in range(values.shape[1]):
            label = key if values.shape[1] == 1 else f"{key} {names[axis]}"
            panel.plot(numbers, values[:, axis], marker="o", label=label)
    panel.set_xlabel("cycle")
    panel.xaxis.set_major_locator(MaxNLocator(integer=True))
    panel.set_ylabel("value")
    panel.grid(True, alpha=0.3)
    panel.legend()


def _model(figure: Figure, reader: RunReader) -> None:
    models = [m for m in reader.messages(TOPIC_MODEL) if isinstance(m.get("theta"), list)]
    if not models:
        raise BadValue("--what model", str(reader.path), "a log with /bench/model estimates")
    t = np.asarray([m["t"] for m in models], dtype=float)
    width = max(len(m["theta"]) for m in models)
    theta = np.full((len(models), width), np.nan)
    for row, m in enumerate(models):
        theta[row, : len(m["theta"])] = m["theta"]
    top, bottom = figure.subplots(2, 1, sharex=True)
    for i in range(width):
        top.plot(t, theta[:, i], label=f"θ[{i}]")
    top.set_ylabel("estimate")
    top.grid(True, alpha=0.3)
    top.legend(loc="upper right")
    p_trace: Any = [m.get("p_trace") for m in models]
    if all(isinstance(p, (int, float)) for p in p_trace):
        bottom.semilogy(t, p_trace)
    bottom.set_ylabel("trace P")
    bottom.set_xlabel("t, s")
    bottom.grid(True, alpha=0.3)
