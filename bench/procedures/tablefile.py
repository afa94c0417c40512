"""The tuned-table file: CSV text that `learn`/`speedup` save and `play --table` replays.

One row per sample, one integer column per axis, comment lines (``#``) before the rows
naming the axes and what produced the table: the motion and its parameters, the segments
tuned, the verdict and the final figures (``key: value``, values in JSON), so a replay can
be judged against the motion the table was tuned for (`table_facts`). Plain text so it diffs, opens in a spreadsheet,
and rides in the run log as an attachment unchanged. Formatting and parsing are pure; the
command line reads and writes the file.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.procedures.base import Attachment
from drivers.errors import BadValue

MEDIA_TYPE = "text/csv"
"""MIME type of the file, for the run-log attachment."""


@dataclass(frozen=True)
class TableOutput:
    """How a tuning procedure's table becomes its output file: the axes' names and the header facts.

    Attributes:
        axes: the column names.
        about: what produced it (procedure, motion, parameters, interval); the verdict is added.
    """

    axes: tuple[str, ...]
    about: Mapping[str, Any] = field(default_factory=dict)

    def render(self, table: np.ndarray, verdict: str, figures: Mapping[str, Any] | None = None) -> Attachment:
        """The table as ``tuned-table.csv``, with the verdict and ``figures`` (the final errors) in its header."""
        text = format_table(table, self.axes, {**self.about, "verdict": verdict, **(figures or {})})
        return Attachment("tuned-table.csv", text.encode(), MEDIA_TYPE)


def format_table(table: np.ndarray, axes: Sequence[str], about: Mapping[str, Any] | None = None) -> str:
    """The table as CSV text with an ``axes:`` comment and one ``key: value`` comment per ``about`` item.

    Args:
        table: integer codes, (n_samples, n_axes).
        axes: the column names.
        about: what produced it (procedure, motion, duration, verdict, …).
    """
    table = np.asarray(table)
    if table.ndim != 2 or table.shape[1] != len(axes):
        raise BadValue("table shape", table.shape, f"(n_samples, {len(axes)})")
    lines = ["hil-bench command table", f"axes: {','.join(axes)}",
             *(f"{key}: {value if isinstance(value, str) else json.dumps(value)}"
               for key, value in (about or {}).items())]
    out = io.StringIO()
    np.savetxt(out, table.astype(np.int64), fmt="%d", delimiter=",", header="\n".join(lines))
    return out.getvalue()


def parse_table(text: str, where: str = "table") -> np.ndarray:
    """Integer codes (n_samples, n_axes) from :func:`format_table` text (or any integer CSV).

    Raises:
        BadValue: naming ``where``, for text with no rows, ragged rows or non-integer values.
    """
    try:
        table = np.loadtxt(io.StringIO(text), delimiter=",", comments="#", ndmin=2)
    except ValueError as exc:
        raise BadValue(where, str(exc).splitlines()[0], "rows of integer codes separated by commas") from None
    if table.size == 0:
        raise BadValue(where, "no rows", "rows of integer codes separated by commas")
    if not np.all(table == np.rint(table)):
        raise BadValue(where, "non-integer codes", "integer codes")
    return table.astype(np.int64)


def table_facts(text: str) -> dict[str, Any]:
    """The ``key: value`` header lines of :func:`format_table` text (values parsed as JSON where
    they are JSON, else kept as text); {} for a table without them."""
    facts: dict[str, Any] = {}
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        key, sep, value = line[1:].strip().partition(": ")
        if not sep or key == "axes":
            continue
        try:
            facts[key] = json.loads(value)
        except ValueError:
            facts[key] = value
    return facts
