"""Rig profiles (SPEC §4): what each DAC and ADC channel of a node means.

A profile is a TOML file. The bench never hard-codes channel meanings; it reads them here.
Layout::

    [rig]
    name = "demo"                # shown in logs and the console
    plant = "demo"               # the simulated plant behind a virtual node
    sample_interval_s = 0.01     # default clock interval
    default_motion = "demo"      # optional: the motion `bench run` plays when none is named

    [adc]
    ref_code = 3900              # what MUX channel 31 (REF) reads
    ref_tolerance = 40           # slot 0 further than this from ref_code is a MUX slip
    gnd_code = 0                 # what MUX channel 30 (GND) reads

    [[dac]]                      # DAC channels, in order 0..3
    name = "u0"
    unit = "V"
    cal = [[0, -10.0], [4095, 10.0]]   # two (code, value) points of a linear calibration
    safe_code = 2048
    min_code = 0                 # optional operating limits (default 0..4095)
    max_code = 4095
    feedback = "y0"              # optional: the ADC channel that measures this output (an axis)
    max_velocity = 2.0           # optional: unit/s, for motion feasibility
    max_acceleration = 50.0      # optional: unit/s^2

    [[adc.channel]]              # ADC channels on MUX inputs 0..29
    mux = 0
    name = "y0"
    unit = "V"
    cal = [[0, -10.0], [4095, 10.0]]

    [plant]                      # parameters of the simulated plant (its own schema)
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from drivers.errors import ProfileError
from drivers.textfile import read_text

CODE_MIN, CODE_MAX = 0, 4095
DAC_CHANNELS = 4
MUX_CHANNELS = 32
MUX_GND, MUX_REF = 30, 31
INTERVAL_MIN_S, INTERVAL_MAX_S = 100e-6, 1.0
MAX_PROFILE_BYTES = 1 << 20
"""Largest profile file read, bytes: the shipped ones are 2–4 kB; a bigger file is a wrong file."""


@dataclass(frozen=True)
class Calibration:
    """Linear code↔value map through two points (codes, engineering units)."""

    code_a: float
    value_a: float
    code_b: float
    value_b: float

    @property
    def slope(self) -> float:
        """Engineering units per code."""
        return (self.value_b - self.value_a) / (self.code_b - self.code_a)

    def to_value(self, codes: Any) -> Any:
        """Engineering value(s) of code(s)."""
        return self.value_a + (np.asarray(codes, dtype=float) - self.code_a) * self.slope

    def to_code(self, values: Any) -> Any:
        """Code(s), unrounded, of engineering value(s)."""
        return self.code_a + (np.asarray(values, dtype=float) - self.value_a) / self.slope


@dataclass(frozen=True)
class DacChannel:
    """One DAC output: its meaning, limits and safe code."""

    index: int
    name: str
    unit: str
    cal: Calibration
    safe_code: int
    min_code: int = CODE_MIN
    max_code: int = CODE_MAX
    feedback: str | None = None
    max_velocity: float | None = None
    max_acceleration: float | None = None

    @property
    def value_range(self) -> tuple[float, float]:
        """The operating limits (``min_code``..``max_code``) in engineering units, low first."""
        low, high = sorted(float(v) for v in self.cal.to_value([self.min_code, self.max_code]))
        return low, high


@dataclass(frozen=True)
class AdcChannel:
    """One multiplexer input read by the ADC."""

    mux: int
    name: str
    unit: str
    cal: Calibration


@dataclass(frozen=True)
class RigProfile:
    """A parsed, checked rig profile."""

    name: str
    plant: str
    sample_interval_s: float
    ref_code: int
    ref_tolerance: int
    gnd_code: int
    dacs: tuple[DacChannel, ...]
    adcs: tuple[AdcChannel, ...]
    description: str = ""
    default_motion: str | None = None
    plant_params: Mapping[str, Any] = field(default_factory=dict)
    procedure_defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    """``[defaults.<procedure>]`` tables: procedure name → setting name → value, in the channels'
    units. Plain data here; the procedures' catalogue checks the names and values."""
    source: str = "<profile>"
    text: str | None = field(default=None, repr=False, compare=False)
    """The TOML the profile was read from (None when built from a mapping): a run log keeps it."""

    @classmethod
    def load(cls, path: str | Path, option: str = "--rig") -> "RigProfile":
        """Read and check a profile file.

        Args:
            path: the TOML file.
            option: what named the file (every command takes a profile as ``--rig``), for
                the message of a file that cannot be read.

        Raises:
            ProfileError: naming ``option`` and the file: it cannot be opened, is larger than
                `MAX_PROFILE_BYTES`, is not UTF-8, is not TOML; or naming the key that is wrong.
        """
        path = Path(path)
        where = f"{option} {path}"
        text = read_text(path, where, "TOML profile", MAX_PROFILE_BYTES, error=ProfileError)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ProfileError(where, "TOMLDecodeError", f"a readable TOML file ({exc})") from None
        except RecursionError:  # tomllib descends one level per nested array or inline table
            raise ProfileError(where, "arrays or tables nested too deeply", "a TOML profile") from None
        return replace(cls.from_mapping(data, source=path.name), text=text)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<profile>") -> "RigProfile":
        """Build a profile from parsed TOML, raising ProfileError naming the bad key."""
        r = _Reader(source)
        r.only(data, "", {"rig", "adc", "dac", "plant", "defaults"})
        rig = r.table(data, "rig")
        r.only(rig, "rig", {"name", "plant", "sample_interval_s", "description", "default_motion"})
        interval = r.number(rig, "rig", "sample_interval_s", INTERVAL_MIN_S, INTERVAL_MAX_S)
        adc = r.table(data, "adc")
        r.only(adc, "adc", {"ref_code", "ref_tolerance", "gnd_code", "channel"})
        dac_rows = data.get("dac", [])
        if not isinstance(dac_rows, list) or not 1 <= len(dac_rows) <= DAC_CHANNELS:
            raise ProfileError(f"{source}: dac", len(dac_rows) if isinstance(dac_rows, list) else dac_rows,
                               f"a list of 1..{DAC_CHANNELS} [[dac]] tables")
        adc_rows = adc.get("channel", [])
        if not isinstance(adc_rows, list) or len(adc_rows) > MUX_GND:
            raise ProfileError(f"{source}: adc.channel", len(adc_rows) if isinstance(adc_rows, list) else adc_rows,
                               f"a list of at most {MUX_GND} [[adc.channel]] tables")
        plant = data.get("plant", {})
        if not isinstance(plant, Mapping):
            raise ProfileError(f"{source}: plant", plant, "a [plant] table")
        procedure_defaults = r.defaults(data.get("defaults", {}))
        dacs = tuple(r.dac(i, row) for i, row in enumerate(dac_rows))
        adcs = tuple(r.adc(i, row) for i, row in enumerate(adc_rows))
        _unique(source, "adc.channel", [a.name for a in adcs] + [d.name for d in dacs])
        _unique(source, "adc.channel.mux", [a.mux for a in adcs])
        names = {a.name for a in adcs}
        for d in dacs:
            if d.feedback is not None and d.feedback not in names:
                raise ProfileError(f"{source}: dac[{d.index}].feedback", d.feedback, f"one of {sorted(names)}")
        return cls(
            name=r.string(rig, "rig", "name"),
            plant=r.string(rig, "rig", "plant"),
            description=r.optional_string(rig, "rig", "description") or "",
            default_motion=r.optional_string(rig, "rig", "default_motion") or None,
            sample_interval_s=interval,
            ref_code=int(r.number(adc, "adc", "ref_code", CODE_MIN, CODE_MAX, integer=True)),
            ref_tolerance=int(r.number(adc, "adc", "ref_tolerance", 1, 2048, integer=True)),
            gnd_code=int(r.number(adc, "adc", "gnd_code", CODE_MIN, CODE_MAX, integer=True, default=0)),
            dacs=dacs,
            adcs=adcs,
            plant_params=dict(plant),
            procedure_defaults=procedure_defaults,
            source=source,
        )

    def adc(self, name: str) -> AdcChannel:
        """The ADC channel called ``name``."""
        for a in self.adcs:
            if a.name == name:
                return a
        raise ProfileError(f"{self.source}: channel", name, f"one of {[a.name for a in self.adcs]}")

    def dac(self, name: str) -> DacChannel:
        """The DAC channel called ``name``."""
        for d in self.dacs:
            if d.name == name:
                return d
        raise ProfileError(f"{self.source}: channel", name, f"one of {[d.name for d in self.dacs]}")

    @property
    def axes(self) -> tuple[tuple[DacChannel, AdcChannel], ...]:
        """(DAC, feedback ADC) pairs: the closed-loop axes a procedure commands and reads."""
        return tuple((d, self.adc(d.feedback)) for d in self.dacs if d.feedback is not None)

    @property
    def safe_codes(self) -> np.ndarray:
        """Safe code of every DAC channel 0..3 (unused channels at mid-scale)."""
        codes = np.full(DAC_CHANNELS, 2048, dtype=np.int64)
        for d in self.dacs:
            codes[d.index] = d.safe_code
        return codes


def _unique(source: str, what: str, items: list) -> None:
    seen = set()
    for item in items:
        if item in seen:
            raise ProfileError(f"{source}: {what}", item, "unique names and inputs")
        seen.add(item)


class _Reader:
    """Typed access to a TOML mapping; every error names file and key."""

    def __init__(self, source: str) -> None:
        self.source = source

    def where(self, path: str, key: str) -> str:
        return f"{self.source}: {path + '.' if path else ''}{key}"

    def only(self, table: Any, path: str, allowed: set[str]) -> None:
        if not isinstance(table, Mapping):
            raise ProfileError(f"{self.source}: {path or 'profile'}", table, "a table")
        for key in table:
            if key not in allowed:
                raise ProfileError(self.where(path, key), "unknown key", f"one of {sorted(allowed)}")

    def table(self, data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
        value = data.get(key)
        if not isinstance(value, Mapping):
            raise ProfileError(self.where("", key), value, "a table")
        return value

    def string(self, table: Mapping[str, Any], path: str, key: str) -> str:
        value = table.get(key)
        if not isinstance(value, str) or not value:
            raise ProfileError(self.where(path, key), value, "a non-empty string")
        return value

    def optional_string(self, table: Mapping[str, Any], path: str, key: str) -> str | None:
        """``table[key]`` when it is a string, None when absent; anything else is a ProfileError."""
        value = table.get(key)
        if value is not None and not isinstance(value, str):
            raise ProfileError(self.where(path, key), value, "a string")
        return value

    def number(self, table: Mapping[str, Any], path: str, key: str, lo: float, hi: float,
               integer: bool = False, default: float | None = None) -> float:
        value = table.get(key, default)
        ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
        if isinstance(value, bool) or not ok_type or not lo <= value <= hi:
            kind = "an integer" if integer else "a number"
            raise ProfileError(self.where(path, key), value, f"{kind} in {lo:g}..{hi:g}")
        return value

    def defaults(self, tables: Any) -> dict[str, dict[str, Any]]:
        """The ``[defaults]`` table: a table of tables (one per procedure) of values."""
        if not isinstance(tables, Mapping):
            raise ProfileError(f"{self.source}: defaults", tables, "a table of [defaults.<procedure>] tables")
        for procedure, values in tables.items():
            if not isinstance(values, Mapping):
                raise ProfileError(self.where("defaults", procedure), values, "a [defaults.<procedure>] table")
        return {procedure: dict(values) for procedure, values in tables.items()}

    def cal(self, table: Mapping[str, Any], path: str) -> Calibration:
        pts = table.get("cal")
        try:
            (ca, va), (cb, vb) = pts
        except (TypeError, ValueError):
            raise ProfileError(self.where(path, "cal"), pts, "[[code_a, value_a], [code_b, value_b]]") from None
        # float() alone would take strings ("1e3") and NaN or infinity, which make no calibration.
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                   for v in (ca, va, cb, vb)):
            raise ProfileError(self.where(path, "cal"), pts, "two points of finite numbers [[code, value], ...]")
        cal = Calibration(float(ca), float(va), float(cb), float(vb))
        if cal.code_a == cal.code_b or cal.value_a == cal.value_b:
            raise ProfileError(self.where(path, "cal"), pts, "two points with distinct codes and values")
        return cal

    def dac(self, i: int, row: Mapping[str, Any]) -> DacChannel:
        path = f"dac[{i}]"
        self.only(row, path, {"name", "unit", "cal", "safe_code", "min_code", "max_code", "feedback",
                              "max_velocity", "max_acceleration"})
        lo = int(self.number(row, path, "min_code", CODE_MIN, CODE_MAX, integer=True, default=CODE_MIN))
        hi = int(self.number(row, path, "max_code", lo, CODE_MAX, integer=True, default=CODE_MAX))
        limits = {k: self.number(row, path, k, 1e-12, 1e12) for k in ("max_velocity", "max_acceleration") if k in row}
        return DacChannel(
            index=i, name=self.string(row, path, "name"), unit=self.optional_string(row, path, "unit") or "",
            cal=self.cal(row, path), safe_code=int(self.number(row, path, "safe_code", lo, hi, integer=True)),
            min_code=lo, max_code=hi, feedback=self.optional_string(row, path, "feedback"), **limits,
        )

    def adc(self, i: int, row: Mapping[str, Any]) -> AdcChannel:
        path = f"adc.channel[{i}]"
        self.only(row, path, {"mux", "name", "unit", "cal"})
        return AdcChannel(
            mux=int(self.number(row, path, "mux", 0, MUX_GND - 1, integer=True)),
            name=self.string(row, path, "name"), unit=self.optional_string(row, path, "unit") or "",
            cal=self.cal(row, path),
        )
