"""The tuned-table file: CSV text that `learn`/`speedup` save and `play --table` replays.

One row per sample, one integer column per axis, comment lines (``#``) before the rows
naming the axes and what produced the table: the motion and its parameters, the segments
tuned, the verdict and the final figures (``key: value``, values in JSON), so a replay can
be judged against the motion the table was tuned for (`table_facts`). Plain text so it
diffs, opens in a spreadsheet, and rides in the run log as an attachment unchanged.
Formatting and parsing are pure; `read_table_file` reads and checks a file the user names
(``--table``, ``--initial-table``) so that whatever is wrong with it is said before a run starts.
"""

from __future__ import annotations

import io
import json
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.motion.motion import check_table_samples, max_table_samples
from bench.procedures.base import Attachment
from drivers.errors import BadValue
from drivers.profile import RigProfile
from drivers.textfile import read_text

_CODE_BOUND = 2**31
"""Magnitude no code reaches (they are 12-bit): beyond it a value is not a code at all, and
int64 could not even hold it exactly; the rig's own limits are checked in `read_table_file`."""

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
        with warnings.catch_warnings():  # a file of comments only: said below as "no rows"
            warnings.simplefilter("ignore", UserWarning)
            table = np.loadtxt(io.StringIO(text), delimiter=",", comments="#", ndmin=2)
    except ValueError as exc:
        raise BadValue(where, str(exc).splitlines()[0], "rows of integer codes separated by commas") from None
    if table.size == 0:
        raise BadValue(where, "no rows", "rows of integer codes separated by commas")
    # inf == rint(inf) would pass as an integer and cast to -2**63; so would 1e20.
    beyond = ~(np.abs(table) < _CODE_BOUND)
    if beyond.any():
        row, col = (int(v) for v in np.argwhere(beyond)[0])
        raise BadValue(f"{where} row {row + 1} column {col + 1}", float(table[row, col]),
                       f"an integer code (of magnitude below {_CODE_BOUND})")
    if not np.all(table == np.rint(table)):
        raise BadValue(where, "non-integer codes", "integer codes")
    return table.astype(np.int64)


_BYTES_PER_ROW_AXIS = 16
"""Text a table row may take per axis, bytes, for the file-size bound: a code is at most five
characters and a comma ("-4095,"); the rest is room for spaces and comment lines."""


def read_table_file(path: Path, option: str, profile: RigProfile) -> np.ndarray:
    """A saved command table read and checked for ``profile``'s rig (`read_saved_table`'s codes)."""
    return read_saved_table(path, option, profile)[0]


def read_saved_table(path: Path, option: str, profile: RigProfile) -> tuple[np.ndarray, dict[str, Any]]:
    """A saved command table and its header's facts (`table_facts`), read once and checked for
    ``profile``'s rig, before any run starts.

    Refused, each with a `BadValue` naming ``option`` and the file: a file that cannot be
    opened (missing, a directory, no permission); one larger than the longest table this
    machine's memory holds (`bench.motion.motion.max_table_samples`) could be written; text
    that is not UTF-8 or not rows of integer codes (`parse_table`: inf and nan included); a
    column count other than the rig's axes; a code outside its DAC's limits
    (``min_code``..``max_code``), which the runner would otherwise refuse only as the run
    starts.

    Args:
        path: the file.
        option: the option that named it (``"--table"``), for the messages.
        profile: the rig profile: its axes and each axis's DAC limits.
    """
    where = f"{option} {path}"
    n_axes = len(profile.axes)
    max_bytes = max_table_samples(n_axes) * _BYTES_PER_ROW_AXIS * n_axes
    text = read_text(path, where, "CSV table", max_bytes,
                     too_big=f"a table of at most {max_table_samples(n_axes)} rows (this machine's memory)")
    table = parse_table(text, where)
    if table.shape[1] != n_axes:
        raise BadValue(f"{where} columns", table.shape[1], f"{n_axes}, one per axis of the rig")
    check_table_samples(len(table), n_axes, f"{where} rows")
    for j, (dac, _) in enumerate(profile.axes):
        outside = np.flatnonzero((table[:, j] < dac.min_code) | (table[:, j] > dac.max_code))
        if outside.size:
            row = int(outside[0])
            raise BadValue(f"{where} row {row + 1} column {j + 1} (dac {dac.name})", int(table[row, j]),
                           f"{dac.min_code}..{dac.max_code}, the channel's limits")
    return table, table_facts(text)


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
