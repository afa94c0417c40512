"""A campaign's results table (CSV) and its summary: a pivot of chosen figures over the grid, printed and plotted.

A row is one run: its grid values, seed, verdict, exit code and reason, then every figure
of its JSON result flattened — nested objects as dotted names (``saturation_validation.saturated``),
short lists of numbers one column per element (``peak_error.0``, ``peak_error.1``); a figure
named like a grid key or seed is ``result.NAME``. Long
arrays (impulse and frequency responses, per-cycle histories) stay in the run's log and
its record in ``runs.jsonl``; they do not fit a table.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from bench.campaign.spec import Campaign

# Lists up to this long are spread over columns (per-axis figures); longer ones are arrays.
_MAX_SPREAD = 8
# Result keys that are the run's identity, not its figures (the row has them already).
_NOT_FIGURES = {"procedure", "rig", "transport", "log", "verdict", "reason"}


def flatten(value: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}, "e": [2, 3]}`` → ``{"a.b": 1, "e.0": 2, "e.1": 3}`` (long or nested lists left out)."""
    out: dict[str, Any] = {}
    if isinstance(value, dict):
        for key, item in value.items():
            out.update(flatten(item, f"{prefix}.{key}" if prefix else str(key)))
    elif isinstance(value, list):
        if len(value) <= _MAX_SPREAD and all(_scalar(v) for v in value):
            for i, item in enumerate(value):
                out[f"{prefix}.{i}"] = item
    elif _scalar(value):
        out[prefix] = value
    return out


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, (bool, int, float, str))


def rows(campaign: Campaign, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One flat row per record: grid values, seed, verdict, exit code, reason, log, then the figures."""
    out = []
    for record in records:
        row: dict[str, Any] = {**record["point"], "seed": record["seed"], "verdict": record["verdict"],
                               "exit_code": record["exit_code"], "reason": record["reason"], "log": record["log"]}
        report = {k: v for k, v in (record["report"] or {}).items() if k not in _NOT_FIGURES}
        for key, value in flatten(report).items():
            row[f"result.{key}" if key in row else key] = value  # e.g. mracs's `cycles` beside a grid key `cycles`
        out.append(row)
    return out


def write_csv(path: Path, table: list[dict[str, Any]]) -> None:
    """Write the rows with the union of their columns, in order of first appearance (missing cells empty)."""
    columns: dict[str, None] = {}
    for row in table:
        columns.update(dict.fromkeys(row))
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(columns), restval="")
        writer.writeheader()
        writer.writerows(table)


def _number(value: Any) -> float | None:
    """A cell as a number (true/false → 1/0, so a mean is a fraction), or None."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)) and math.isfinite(value):
        return float(value)
    return None


def pivot(campaign: Campaign, table: list[dict[str, Any]], figure: str) -> dict[str, Any]:
    """A figure's values gathered by (rows value, columns value) over the seeds and any other grid keys.

    Returns:
        ``{"figure", "rows", "columns", "row_values", "column_values", "cells": {(r, c): [values]}}``;
        ``c`` is None without a columns key. Runs without a number for the figure are left out.

    Raises:
        KeyError: no row has the figure (the summary names a column the results do not have).
    """
    spec = campaign.summary
    if not any(figure in row for row in table):
        raise KeyError(figure)
    row_values = _ordered(row[spec.rows] for row in table)
    column_values = _ordered(row[spec.columns] for row in table) if spec.columns else [None]
    cells: dict[tuple[Any, Any], list[float]] = {(r, c): [] for r in row_values for c in column_values}
    for row in table:
        value = _number(row.get(figure))
        if value is not None:
            cells[(row[spec.rows], row[spec.columns] if spec.columns else None)].append(value)
    return {"figure": figure, "rows": spec.rows, "columns": spec.columns, "row_values": row_values,
            "column_values": column_values, "cells": cells}


def _label(value: Any) -> str:
    return "none" if value == "" else str(value)  # the grid's empty --fault point


def _ordered(values: Any) -> list[Any]:
    return list(dict.fromkeys(values))


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def summary_text(campaign: Campaign, table: list[dict[str, Any]]) -> str:
    """The summary as text: per figure, its mean over seeds (and the grid keys not shown) in each cell, with n."""
    blocks = []
    spec = campaign.summary
    for figure in spec.figures:
        p = pivot(campaign, table, figure)
        head = [spec.rows] + ([f"{spec.columns}={_label(c)}" for c in p["column_values"]] if spec.columns else ["mean"])
        lines = [head]
        for r in p["row_values"]:
            cells = []
            for c in p["column_values"]:
                values = p["cells"][(r, c)]
                mean = _mean(values)
                cells.append("—" if mean is None else f"{mean:.4g} (n={len(values)})")
            lines.append([_label(r), *cells])
        widths = [max(len(line[i]) for line in lines) for i in range(len(head))]
        title = f"{figure}: mean over seeds {list(campaign.seeds)}"
        others = [k for k in campaign.grid_keys if k not in (spec.rows, spec.columns)]
        if others:
            title += " and " + ", ".join(others)
        body = ["  ".join(cell.ljust(w) for cell, w in zip(line, widths)).rstrip() for line in lines]
        blocks.append("\n".join([title, *body]))
    return "\n\n".join(blocks)


def plot_summary(campaign: Campaign, table: list[dict[str, Any]], path: Path) -> None:
    """PNG: one panel per figure, the figure against the rows key, one line per columns value; dots are single runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    spec = campaign.summary
    fig, axes = plt.subplots(len(spec.figures), 1, figsize=(7, 3.2 * len(spec.figures)), squeeze=False)
    for ax, figure in zip(axes[:, 0], spec.figures):
        p = pivot(campaign, table, figure)
        numeric = all(_number(r) is not None for r in p["row_values"])
        xs = [float(r) for r in p["row_values"]] if numeric else list(range(len(p["row_values"])))
        for c in p["column_values"]:
            label = f"{spec.columns}={_label(c)}" if spec.columns else "mean"
            means = [_mean(p["cells"][(r, c)]) for r in p["row_values"]]
            shown = [(x, m) for x, m in zip(xs, means) if m is not None]
            if not shown:
                continue
            line, = ax.plot([x for x, _ in shown], [m for _, m in shown], marker="o", label=label)
            for x, r in zip(xs, p["row_values"]):
                values = p["cells"][(r, c)]
                ax.plot([x] * len(values), values, ".", color=line.get_color(), alpha=0.4)
        if numeric and min(xs) > 0 and max(xs) / min(xs) >= 10:
            ax.set_xscale("log")
            ax.minorticks_off()
        ax.set_xticks(xs, [_label(r) for r in p["row_values"]])  # the grid's own values
        ax.set_xlabel(spec.rows)
        ax.set_ylabel(figure)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    axes[0, 0].set_title(f"campaign {campaign.name}: {campaign.procedure}, seeds {list(campaign.seeds)}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
