"""Tracking errors of a cycle summary — feedback codes, one per axis — in the axes' engineering units."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from drivers.profile import AdcChannel, DacChannel


@dataclass(frozen=True)
class ErrorUnits:
    """How per-axis error fields are shown: in codes, or scaled to each axis's unit.

    Attributes:
        scales: units per feedback code of each axis (the slope of its feedback calibration).
        units: each axis's unit (its DAC channel's, as the live traces use).
        fields: the summary fields that are such errors (the procedure spec's ``error_fields``).
        in_units: show them in units (True) or codes (False).
    """

    scales: tuple[float, ...] = ()
    units: tuple[str, ...] = ()
    fields: frozenset[str] = frozenset()
    in_units: bool = True

    @classmethod
    def of(cls, axes: Sequence[tuple[DacChannel, AdcChannel]], fields: Sequence[str] = (),
           in_units: bool = True) -> ErrorUnits:
        """For the profile's ``axes``: one scale and unit per axis."""
        return cls(tuple(abs(float(adc.cal.to_value(1.0)) - float(adc.cal.to_value(0.0))) for _, adc in axes),
                   tuple(dac.unit or "units" for dac, _ in axes), frozenset(fields), in_units)

    def converts(self, key: str, value: Any) -> bool:
        """``value`` of field ``key`` is an error per axis this converts (in units or not)."""
        return (key in self.fields and isinstance(value, (list, tuple)) and len(value) == len(self.scales)
                and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value))

    def shown(self, key: str, value: Any) -> Any:
        """The value as shown: an error field scaled to units when `in_units`, else unchanged."""
        if self.in_units and self.converts(key, value):
            return [float(v) * s for v, s in zip(value, self.scales)]
        return value

    def label(self, key: str) -> str:
        """The unit of an error field as shown (``"mm"``, ``"rad/mm"``, ``"codes"``), or ""."""
        if key not in self.fields or not self.scales:
            return ""
        return "/".join(dict.fromkeys(self.units)) if self.in_units else "codes"
