"""Motion files (TOML): parsing, validation, parameters and the boundary-condition cascade.

Layout (the shipped files in ``bench/motions/`` are worked examples)::

    [motion]
    description = "Vernon table 6.14 test cycle"
    units = "codes"                 # "codes", "joint" (unit below) or "world" (x, y, z in m/mm)
    axes = ["swing", "vertical", "horizontal"]
    unit = "codes"                  # joint: one unit or one per axis: "rad", "deg", "m", "mm", "um"
    law = "quintic"                 # default law of law segments
    rig = "robot"                   # optional: the profile that calibrates joint/world units
    sample_interval_s = 0.01        # optional: the interval the motion was designed for
    repeat = 1                      # optional: play the segment list this many times
    duration_scale = 1.0            # optional: stretch the motion in time (durations × s,
                                    #   k-th derivative conditions ÷ s^k: the same path)

    [params]                        # parameters with defaults, set with --param NAME=VALUE
    rise = 2.0
    payload = false

    [start]                         # initial state; vel/acc/jerk/snap default to 0
    pos = [1163, 1535, 1676]        # a list per axis, a table {swing = 1163, …} or one number

    [[segment]]
    name = "rise"
    duration = "rise"               # a number, or a parameter name ("-name" negates)
    tuned = true
    law = "quintic"                 # linear, cubic, quintic, septic or nonic: rest conditions
    end = { pos = [2431, 2559, 2751] }    # pos required; vel/acc … default to 0

    [[segment]]                     # a general law: name the cascaded start conditions
    name = "blend"
    degree = 4
    start = ["pos", "vel", "acc"]
    end = { vel = 0, acc = 0 }

    [[segment]]
    name = "hold"
    kind = "dwell"                  # hold the position; "pos = …" steps to a new level
    duration = 1.0

Each segment's start conditions are the previous segment's end state (its value and
derivatives), so the motion is continuous to every derivative the next law asks for.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bench.motion.kinematics import world_to_joint
from bench.motion.motion import UNIT_SCALE, UNITS, Motion, Segment
from bench.motion.poly import CONDITIONS, MAX_DEGREE, end_state, solve_poly
from drivers.errors import BadValue
from drivers.profile import DAC_CHANNELS
from drivers.textfile import read_text

MOTIONS_DIR = Path(__file__).resolve().parent.parent / "motions"
#: Named rest-to-rest laws: the conditions each imposes at both ends.
LAWS = {"linear": CONDITIONS[:1], "cubic": CONDITIONS[:2], "quintic": CONDITIONS[:3],
        "septic": CONDITIONS[:4], "nonic": CONDITIONS[:5]}
_TRUE, _FALSE = {"true", "yes", "on"}, {"false", "no", "off"}


def shipped_motions() -> list[str]:
    """Names of the motions shipped in ``bench/motions/``."""
    return sorted(p.stem for p in MOTIONS_DIR.glob("*.toml"))


def load_motion(name_or_path: str, params: Mapping[str, float | bool] | None = None) -> Motion:
    """Load a shipped motion by name (``"vernon-6.14"``) or any motion file by path.

    Args:
        name_or_path: a shipped name or a path to a ``.toml`` file.
        params: values for the file's declared parameters (``{"rise": 1.5}``).

    Raises:
        BadValue: an unknown name, an unreadable file, an unknown parameter, or any invalid
            field, naming the file, segment, axis and field.
    """
    expected = f"one of {shipped_motions()} or a path to a .toml motion"
    if not isinstance(name_or_path, str) or not name_or_path.strip():
        raise BadValue("--motion", name_or_path, expected)  # Path("") is the current directory
    path = Path(name_or_path)
    if path.suffix != ".toml" and not path.exists():
        path = MOTIONS_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise BadValue("--motion", name_or_path, expected)
    return motion_from_mapping(read_toml(path, "--motion"), params, source=str(path), default_name=path.stem)


MAX_TOML_BYTES = 1 << 20
"""Largest motion file read, bytes: the shipped ones are 1–3 kB, and a motion's length is set
by its durations, not by its text; a bigger file is a wrong file."""


def read_toml(path: Path, option: str) -> dict[str, Any]:
    """A motion file parsed, or a `BadValue` naming ``option`` and the file.

    Refused: a file that cannot be opened (missing, a directory, no permission), one larger
    than `MAX_TOML_BYTES`, one that is not UTF-8 text (TOML is UTF-8 by definition) and one
    that is not TOML.
    """
    where = f"{option} {path}"
    text = read_text(path, where, "TOML motion file", MAX_TOML_BYTES)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise BadValue(where, "TOMLDecodeError", f"a readable TOML motion file ({exc})") from None
    except RecursionError:  # tomllib descends one level per nested array or inline table
        raise BadValue(where, "arrays or tables nested too deeply", "a TOML motion file") from None


def parse_params(items: Iterable[str]) -> dict[str, float | bool]:
    """``["rise=1.5", "payload=true"]`` (the ``--param`` arguments) → ``{"rise": 1.5, "payload": True}``."""
    out: dict[str, float | bool] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise BadValue("--param", item, "NAME=VALUE")
        if text.lower() in _TRUE | _FALSE:
            out[name] = text.lower() in _TRUE
            continue
        try:
            out[name] = float(text)
        except ValueError:
            raise BadValue(f"--param {name}", text, "a number or true/false") from None
    return out


def motion_from_mapping(data: Mapping[str, Any], params: Mapping[str, float | bool] | None = None,
                        source: str = "<motion>", default_name: str = "motion") -> Motion:
    """Build and solve a motion from parsed TOML (see the module docstring for the layout)."""
    return _Builder(source).build(data, dict(params or {}), default_name)


class _Builder:
    """Reads one motion mapping; every error names the file, segment, axis and field."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.params: dict[str, float | bool] = {}
        self.axes: tuple[str, ...] = ()
        self.duration_scale = 1.0

    def fail(self, where: str, got: object, expected: str) -> BadValue:
        return BadValue(f"{self.source}: {where}", got, expected)

    def only(self, table: Any, where: str, allowed: set[str]) -> Mapping[str, Any]:
        if not isinstance(table, Mapping):
            raise self.fail(where, table, "a table")
        for key in table:
            if key not in allowed:
                raise self.fail(f"{where}.{key}" if where else key, "unknown key", f"one of {sorted(allowed)}")
        return table

    # -- values -----------------------------------------------------------------------------
    def number(self, value: Any, where: str) -> float:
        if isinstance(value, str):
            sign, name = (-1.0, value[1:]) if value.startswith("-") else (1.0, value)
            ref = self.params.get(name)
            if ref is None or isinstance(ref, bool):
                numeric = sorted(k for k, v in self.params.items() if not isinstance(v, bool))
                raise self.fail(where, value, f"a number or one of the numeric parameters {numeric}")
            return sign * float(ref)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(where, value, "a finite number")
        return float(value)

    def flag(self, value: Any, where: str) -> bool:
        if isinstance(value, str) and isinstance(self.params.get(value), bool):
            return bool(self.params[value])
        if not isinstance(value, bool):
            raise self.fail(where, value, "true, false or a true/false parameter")
        return value

    def per_axis(self, value: Any, where: str) -> np.ndarray:
        """One number per axis from a number, a list in axis order or a table by axis name."""
        n = len(self.axes)
        if isinstance(value, list):
            if len(value) != n:
                raise self.fail(where, value, f"{n} values, one per axis {list(self.axes)}")
            return np.array([self.number(v, f"{where}[{self.axes[j]}]") for j, v in enumerate(value)])
        if isinstance(value, Mapping):
            for key in value:
                if key not in self.axes:
                    raise self.fail(f"{where}.{key}", "unknown axis", f"one of {list(self.axes)}")
            missing = [a for a in self.axes if a not in value]
            if missing:
                raise self.fail(where, f"no value for axis {missing[0]}", f"a value for every axis {list(self.axes)}")
            return np.array([self.number(value[a], f"{where}.{a}") for a in self.axes])
        return np.full(n, self.number(value, where))

    # -- the file ---------------------------------------------------------------------------
    def build(self, data: Mapping[str, Any], overrides: dict[str, float | bool], default_name: str) -> Motion:
        self.only(data, "", {"motion", "params", "start", "segment"})
        head = self.only(data.get("motion", {}), "motion",
                         {"name", "description", "units", "axes", "unit", "law", "rig", "sample_interval_s", "repeat",
                          "duration_scale"})
        self.read_params(data.get("params", {}), overrides)
        units = head.get("units", "codes")
        if units not in UNITS:
            raise self.fail("motion.units", units, f"one of {UNITS}")
        axes = head.get("axes")
        # Names are checked to be strings before set(): a list or table among them is unhashable.
        if (not isinstance(axes, list) or not 1 <= len(axes) <= DAC_CHANNELS
                or not all(isinstance(a, str) and a for a in axes) or len(set(axes)) != len(axes)):
            raise self.fail("motion.axes", axes, f"a list of 1..{DAC_CHANNELS} distinct axis names")
        if units == "world" and axes != ["x", "y", "z"]:
            raise self.fail("motion.axes", axes, '["x", "y", "z"] for a world motion')
        self.axes = tuple(axes)
        axis_units = self.read_units(units, head.get("unit"))
        rig = head.get("rig")
        if rig is not None and (not isinstance(rig, str) or not rig):
            raise self.fail("motion.rig", rig, "a rig profile name")
        law = head.get("law", "quintic")
        if not isinstance(law, str) or law not in LAWS:
            raise self.fail("motion.law", law, f"one of {sorted(LAWS)}")
        interval = head.get("sample_interval_s")
        if interval is not None:
            interval = self.number(interval, "motion.sample_interval_s")
            if interval <= 0:
                raise self.fail("motion.sample_interval_s", interval, "> 0 s")
        repeat = self.number(head.get("repeat", 1), "motion.repeat")
        if repeat != int(repeat) or not 1 <= repeat <= 10_000:
            raise self.fail("motion.repeat", repeat, "a whole number 1..10000")
        self.duration_scale = self.number(head.get("duration_scale", 1.0), "motion.duration_scale")
        if self.duration_scale <= 0:
            raise self.fail("motion.duration_scale", self.duration_scale, "a factor > 0")
        rows = data.get("segment")
        if not isinstance(rows, list) or not rows:
            raise self.fail("segment", rows, "one or more [[segment]] tables")
        names = [self.segment_name(i, row) for i, row in enumerate(rows)]
        if len(set(names)) != len(names):
            dup = next(n for n in names if names.count(n) > 1)
            raise self.fail(f"segment '{dup}'", "duplicate name", "unique segment names")
        state = self.read_start(data.get("start"))
        if units == "world":
            self.check_reachable("start", state["pos"], axis_units)
        segments = []
        for k in range(int(repeat)):
            for name, row in zip(names, rows):
                seg, state = self.solve_segment(name if k == 0 else f"{name}#{k + 1}", row, state, law)
                if units == "world":
                    self.check_reachable(seg.name, state["pos"], axis_units)
                segments.append(seg)
        return Motion(
            name=str(head.get("name", default_name)), units=units, coordinates=self.axes, axis_units=axis_units,
            segments=tuple(segments), params=dict(self.params), description=str(head.get("description", "")),
            rig=rig, sample_interval_s=interval, source=self.source,
        )

    def read_params(self, table: Any, overrides: dict[str, float | bool]) -> None:
        if not isinstance(table, Mapping):
            raise self.fail("params", table, "a table of parameter = default")
        for name, value in table.items():
            if isinstance(value, bool):
                self.params[name] = value
            elif isinstance(value, (int, float)) and math.isfinite(value):
                self.params[name] = float(value)
            else:
                raise self.fail(f"params.{name}", value, "a number or true/false")
        for name, value in overrides.items():
            declared = self.params.get(name)
            if declared is None:
                raise BadValue(f"{self.source}: motion parameter", name, f"one of {sorted(self.params)}")
            numeric = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if not (isinstance(value, bool) if isinstance(declared, bool) else numeric):
                expected = "true/false" if isinstance(declared, bool) else "a number"
                raise BadValue(f"{self.source}: parameter {name}", value, expected)
            self.params[name] = value if isinstance(value, bool) else float(value)

    def read_units(self, units: str, unit: Any) -> tuple[str, ...]:
        n = len(self.axes)
        if units == "codes":
            if unit not in (None, "codes"):
                raise self.fail("motion.unit", unit, '"codes" (or nothing) for a motion in codes')
            return ("codes",) * n
        allowed = ("m", "mm") if units == "world" else tuple(UNIT_SCALE)
        if unit is None and units == "world":
            unit = "m"
        listed = unit if isinstance(unit, list) else [unit] * n
        if len(listed) != n or any(u not in allowed for u in listed):
            raise self.fail("motion.unit", unit, f"one of {allowed}, or a list of one per axis")
        if units == "world" and len(set(listed)) != 1:
            raise self.fail("motion.unit", unit, "one length unit for x, y and z")
        return tuple(listed)

    def read_start(self, table: Any) -> dict[str, np.ndarray]:
        start = self.only(table if table is not None else None, "start", set(CONDITIONS))
        if "pos" not in start:
            raise self.fail("start.pos", "missing", "the initial position of every axis")
        return {c: self.per_axis(start.get(c, 0.0), f"start.{c}") / self.duration_scale**k
                for k, c in enumerate(CONDITIONS)}

    def segment_name(self, i: int, row: Any) -> str:
        name = row.get("name") if isinstance(row, Mapping) else None
        if not isinstance(name, str) or not name:
            raise self.fail(f"segment[{i}].name", name, "a non-empty string")
        return name

    def check_reachable(self, where: str, pos: np.ndarray, axis_units: tuple[str, ...]) -> None:
        try:
            world_to_joint(pos * UNIT_SCALE[axis_units[0]][1])
        except BadValue as exc:
            place = "start.pos" if where == "start" else f"segment '{where}' end"
            raise self.fail(f"{place} {exc.what}", exc.got, exc.expected) from None

    # -- one segment --------------------------------------------------------------------------
    def solve_segment(self, name: str, row: Mapping[str, Any], state: dict[str, np.ndarray],
                      default_law: str) -> tuple[Segment, dict[str, np.ndarray]]:
        where = f"segment '{name}'"
        kind = row.get("kind", "law")
        if kind not in ("law", "dwell"):
            raise self.fail(f"{where}.kind", kind, '"law" or "dwell"')
        common = {"name", "kind", "duration", "tuned"}
        self.only(row, where, common | ({"pos"} if kind == "dwell" else {"law", "degree", "start", "end"}))
        if "duration" not in row:
            raise self.fail(f"{where}.duration", "missing", "a duration in s")
        duration = self.number(row["duration"], f"{where}.duration") * self.duration_scale
        if duration <= 0:
            raise self.fail(f"{where}.duration", duration, "a duration > 0 s")
        tuned = self.flag(row.get("tuned", False), f"{where}.tuned")
        if kind == "dwell":
            held = self.per_axis(row["pos"], f"{where}.pos") if "pos" in row else state["pos"]
            new_state = {c: (held.copy() if c == "pos" else np.zeros(len(self.axes))) for c in CONDITIONS}
            return Segment(name, "dwell", duration, tuned, tuple(np.array([p]) for p in held), "dwell"), new_state
        start_names, end = self.conditions(where, row, default_law)
        coeffs = []
        for j, axis in enumerate(self.axes):
            try:
                c = solve_poly(duration, {k: state[k][j] for k in start_names}, {k: v[j] for k, v in end.items()})
            except BadValue as exc:
                raise self.fail(f"{where} axis {axis}: {exc.what}", exc.got, exc.expected) from None
            coeffs.append(c)
        ends = [end_state(c, duration) for c in coeffs]
        new_state = {k: np.array([e[k] for e in ends]) for k in CONDITIONS}
        label = row.get("law", default_law) if "degree" not in row else f"degree {len(coeffs[0]) - 1}"
        return Segment(name, "law", duration, tuned, tuple(coeffs), label), new_state

    def conditions(self, where: str, row: Mapping[str, Any],
                   default_law: str) -> tuple[list[str], dict[str, np.ndarray]]:
        """Names of the cascaded start conditions and per-axis end values of a law segment."""
        end_table = self.only(row.get("end", {}), f"{where}.end", set(CONDITIONS))
        end = {k: self.per_axis(v, f"{where}.end.{k}") / self.duration_scale ** CONDITIONS.index(k)
               for k, v in end_table.items()}
        if "degree" in row:
            if "law" in row:
                raise self.fail(f"{where}.law", row["law"], "either law or degree, not both")
            degree = row["degree"]
            if isinstance(degree, bool) or not isinstance(degree, int) or not 1 <= degree <= MAX_DEGREE:
                raise self.fail(f"{where}.degree", degree, f"an integer 1..{MAX_DEGREE}")
            start_names = row.get("start", list(end_table))
            if not isinstance(start_names, list) or any(s not in CONDITIONS for s in start_names) \
                    or len(set(start_names)) != len(start_names):
                raise self.fail(f"{where}.start", start_names, f"a list of distinct names from {CONDITIONS}")
            count = len(start_names) + len(end)
            if count != degree + 1:
                raise self.fail(f"{where} conditions", f"{count} ({len(start_names)} start + {len(end)} end)",
                                f"{degree + 1} for a degree-{degree} law")
            return list(start_names), end
        law = row.get("law", default_law)
        if not isinstance(law, str) or law not in LAWS:
            raise self.fail(f"{where}.law", law, f"one of {sorted(LAWS)}")
        if "start" in row:
            raise self.fail(f"{where}.start", row["start"], f"nothing: a {law} law cascades {list(LAWS[law])}")
        allowed = LAWS[law]
        for key in end:
            if key not in allowed:
                raise self.fail(f"{where}.end.{key}", "too many conditions",
                                f"only {list(allowed)} for a {law} law (degree {2 * len(allowed) - 1}); "
                                "use degree = N for other sets")
        if "pos" not in end:
            raise self.fail(f"{where}.end.pos", "missing", "the end position of every axis")
        zeros = np.zeros(len(self.axes))
        return list(allowed), {k: end.get(k, zeros) for k in allowed}
