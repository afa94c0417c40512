"""Parameters of the hydraulic robot plant: defaults, the profile's ``[plant]`` schema, checks.

Every value is in SI units in joint coordinates: axis 1 (swing) and axis 2 (vertical) are
rotary (rad, N·m, m³/rad), axis 3 (horizontal) is linear (m, N, m²). The defaults and the
reason for each are tabled in ``virtual_rig/README.md``; a profile may override any of them.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drivers.errors import ProfileError
from drivers.profile import CODE_MAX, CODE_MIN

AXES = ("axis1", "axis2", "axis3")

GLOBAL_DEFAULTS: dict[str, float] = {
    "payload_kg": 0.0,             # Vernon's "loaded" condition is 16.2 kg
    "max_substep_s": 0.002,        # sub-step limit: five sub-steps per 10 ms sample
    "supply_pa": 7.0e6,            # relief-valve setting of the power pack
    "pump_flow_m3s": 3.4e-4,       # pump delivery (about 20 L/min)
    "pump_droop": 0.05,            # fraction of supply_pa lost at full pump delivery
    "accumulator_m3_per_pa": 1.5e-11,  # supply-line capacitance (hoses + small accumulator)
    "oil_bulk_pa": 1.4e9,          # bulk modulus of air-free mineral oil
    "oil_warmup_s": 1800.0,        # time constant of the oil-temperature rise over a session
    "warm_air_gain": 0.5,          # relative rise of entrained air when the oil is warm
    "coupling_12": 0.12,           # product of inertia of axes 1-2 as a fraction of sqrt(J1 J2)
    "noise_spike_rate": 0.0003,    # probability per sample per axis of a ~5-code spike
    "noise_spike_codes": 5.0,      # size of those spikes (Vernon ch. 8.4.4: "about 5 units")
    "drift_codes_per_sqrt_s": 0.1,  # random walk of pot supply against ADC reference
}

_COMMON_AXIS: dict[str, Any] = {
    "displacement": 1.0e-4,        # actuator displacement, m³/rad (rotary) or m² (linear)
    "volume_m3": 1.5e-4,           # oil volume under compression, both chambers + hoses
    "air_fraction": 0.004,         # entrained air (by volume at atmospheric pressure)
    "valve_flow_m3s": 1.6e-4,      # valve flow at full spool and full supply drop
    "valve_tau_s": 0.002,          # spool time constant (Moog 76: ~80 Hz bandwidth)
    "null_gain": [1.8, 0.6],       # flow gain at null relative to nominal, +/- spool
    "flow_knee": math.inf,         # spool opening where the flow gain has drooped to 2^(-1/order)
    "flow_knee_order": 2.0,        # sharpness of that droop (large: a hard flow limit)
    "null_width": 0.03,            # spool fraction over which the null gain fades out
    "valve_offset": 0.0,           # spool null offset (fraction of full stroke)
    "leakage_m3s_per_pa": 3.0e-13,  # cross-piston + valve leakage coefficient
    "coulomb": 0.0,                # Coulomb (seal) friction, N·m or N
    "breakaway": 0.0,              # static (breakaway) friction, N·m or N (at least coulomb)
    "stribeck_velocity": 0.01,     # speed (rad/s or m/s) over which friction falls to Coulomb
    "viscous": 0.0,                # viscous friction, N·m·s/rad or N·s/m
    "gain_per_code": 0.006,        # analogue loop: spool fraction per code of error
    "pressure_feedback_per_pa": 0.0,  # spool fraction per Pa of (high-passed) load pressure
    "pressure_filter_s": 0.3,      # high-pass time constant of the pressure feedback
    "noise_codes": 1.0,            # potentiometer + ADC noise, standard deviation
    "offset_codes": 0.0,           # ADC reading minus loop feedback (pot / amplifier offsets)
    "travel_codes": [40, 4055],    # end stops, in feedback codes
}

AXIS_DEFAULTS: dict[str, dict[str, Any]] = {
    "axis1": {**_COMMON_AXIS, "inertia_kgm2": 5.0,
              "displacement": 1.0e-4, "volume_m3": 1.3e-4, "valve_flow_m3s": 2.48e-4, "flow_knee": 0.631, "flow_knee_order": 6.0,
              "valve_offset": 0.004, "coulomb": 20.0, "breakaway": 45.0, "viscous": 40.0,
              "gain_per_code": 0.0045, "pressure_feedback_per_pa": 1.25e-9,
              "noise_codes": 0.5, "offset_codes": 1.0, "travel_codes": [60, 4035]},
    "axis2": {**_COMMON_AXIS, "inertia_kgm2": 2.0, "mass_kg": 50.0, "cg_m": 0.35,
              "displacement": 2.1e-4, "volume_m3": 5.5e-4, "valve_flow_m3s": 2.10e-4, "flow_knee": 0.631, "flow_knee_order": 6.0,
              "valve_offset": -0.006, "coulomb": 50.0, "breakaway": 120.0, "stribeck_velocity": 0.03, "viscous": 60.0,
              "gain_per_code": 0.0061, "pressure_feedback_per_pa": 1.25e-8,
              "noise_codes": 0.6, "offset_codes": -1.5},
    "axis3": {**_COMMON_AXIS, "mass_kg": 45.0, "cg_m": -0.3,
              "displacement": 5.0e-4, "volume_m3": 1.3e-3, "air_fraction": 0.008,
              "valve_flow_m3s": 2.7e-4, "valve_offset": 0.008, "coulomb": 120.0, "breakaway": 240.0, "stribeck_velocity": 0.02,
              "viscous": 1000.0, "gain_per_code": 0.0047, "noise_codes": 0.7,
              "offset_codes": 1.0},
}

# Keys that must be strictly positive (a zero would divide or stop the physics).
_POSITIVE = {"max_substep_s", "supply_pa", "pump_flow_m3s", "pump_droop", "accumulator_m3_per_pa",
             "oil_bulk_pa", "oil_warmup_s", "displacement", "volume_m3", "valve_flow_m3s",
             "valve_tau_s", "flow_knee", "flow_knee_order", "null_width", "stribeck_velocity", "pressure_filter_s", "gain_per_code"}
# Keys that may be negative (offsets and the cg of the slide behind its joint reference).
_SIGNED = {"valve_offset", "offset_codes", "cg_m"}
# Largest magnitude of a key, where its default says nothing of its scale (a default of 0) or
# the quantity has a natural ceiling (a probability, a fraction, codes of a 12-bit ADC).
RANGES: dict[str, float] = {
    "payload_kg": 500.0, "noise_spike_rate": 1.0, "noise_spike_codes": 500.0, "drift_codes_per_sqrt_s": 100.0,
    "coupling_12": 1.0, "warm_air_gain": 10.0, "air_fraction": 0.5, "null_width": 1.0, "valve_offset": 0.5,
    "noise_codes": 100.0, "offset_codes": 500.0, "coulomb": 1.0e5, "breakaway": 1.0e5, "viscous": 1.0e6,
    "pressure_feedback_per_pa": 1.0e-5, "mass_kg": 5000.0, "inertia_kgm2": 5000.0, "cg_m": 5.0,
}
RANGE_FACTOR = 1000.0
"""Any other key may be at most this many times its default: beyond that it is a typo, not a plant."""


def resolve(raw: Mapping[str, Any], source: str) -> tuple[dict[str, float], dict[str, dict[str, Any]]]:
    """Merge a profile's ``[plant]`` table onto the defaults, checking every key.

    Args:
        raw: the profile's ``plant_params`` (top-level numbers and ``axis1``..``axis3`` tables).
        source: the profile's file name, used in error messages.

    Returns:
        ``(global_params, axis_params)`` with every default filled in.

    Raises:
        ProfileError: an unknown key, a wrong type, a value out of range (named as
            ``robot.toml: plant.axis2.mass_kg``).
    """
    glob = dict(GLOBAL_DEFAULTS)
    axes = {name: dict(AXIS_DEFAULTS[name]) for name in AXES}
    for key, value in raw.items():
        if key in AXES:
            if not isinstance(value, Mapping):
                raise ProfileError(f"{source}: plant.{key}", value, "a table of axis parameters")
            for sub, sub_value in value.items():
                axes[key][sub] = _check(source, f"{key}.{sub}", sub, sub_value, AXIS_DEFAULTS[key])
        else:
            glob[key] = _check(source, key, key, value, GLOBAL_DEFAULTS)
    if glob["pump_droop"] >= 1:
        raise ProfileError(f"{source}: plant.pump_droop", glob["pump_droop"], "a fraction below 1")
    return glob, axes


def _check(source: str, path: str, key: str, value: Any, allowed: Mapping[str, Any]) -> Any:
    where = f"{source}: plant.{path}"
    if key not in allowed:
        raise ProfileError(where, "unknown key", f"one of {sorted(allowed)}")
    if key == "travel_codes":
        return _check_travel(where, value)
    if key == "null_gain":
        ok = (isinstance(value, list) and len(value) == 2
              and all(_is_number(v) and 0.1 <= v <= 10 for v in value))
        if not ok:
            raise ProfileError(where, value, "[gain_positive, gain_negative], each 0.1..10")
        return [float(v) for v in value]
    if key == "flow_knee" and value == math.inf:
        return value  # the default of axis 3: no droop of the flow gain
    if not _is_number(value):
        raise ProfileError(where, value, "a finite number")
    if key in _POSITIVE and value <= 0:
        raise ProfileError(where, value, "a number > 0")
    if key not in _SIGNED and value < 0:
        raise ProfileError(where, value, "a number >= 0")
    ceiling = RANGES.get(key, RANGE_FACTOR * abs(allowed[key]) if _is_number(allowed[key]) else math.inf)
    if abs(value) > ceiling:
        raise ProfileError(where, value, f"a magnitude at most {ceiling:g}")
    return float(value)


def _check_travel(where: str, value: Any) -> list[float]:
    ok = isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)
    if not ok or not CODE_MIN <= value[0] < value[1] <= CODE_MAX:
        raise ProfileError(where, value, f"[low, high] codes with {CODE_MIN} <= low < high <= {CODE_MAX}")
    return [float(v) for v in value]


def _is_number(value: Any) -> bool:
    # Finite only: NaN passes every `<=`/`<` range check below, and infinity breaks the physics.
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
