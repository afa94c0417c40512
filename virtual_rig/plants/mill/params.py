"""Parameters of the mill plant: defaults, the profile's ``[plant]`` schema and its checks.

The position-loop defaults are Groves's ``modbld.m`` (App. B1) and SPEC §5.2; the drive and
winder defaults are his ACSL macros ``sdrive`` and ``scoilr`` (App. A1, A2); the stand figures
are the Daw test rig's (App. E). The reason for every other choice is tabled in
``virtual_rig/README.md``. SI units unless the key says otherwise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drivers.errors import ProfileError

TONNE_N = 9806.65  # one tonne-force in newtons

DEFAULTS: dict[str, float | bool] = {
    # Position loop, modbld.m.
    "kgap": 25.0,                # loop gain, m³/s of valve flow per m of position error
    "valve_wn_hz": 60.0,         # servo-valve natural frequency
    "valve_zeta": 1.1,           # servo-valve damping ratio
    "bulk_modulus": 1.4e9,       # oil bulk modulus B, Pa
    "kmill": 4.5e8,              # stiffness the capsule works against, N/m
    "area": 0.58,                # capsule area A, m² (App. E: 850 mm bore)
    "oil_volume": 0.0232,        # oil under compression V = 0.04·A, m³
    "damping": 5.0e6,            # capsule/mill damping dd, N·s/m
    "mass": 1.0e5,               # moving mass m, kg
    # Servo valve and amplifier.
    "rated_current_ma": 50.0,    # current at full spool travel (App. D: 2.5 V range at 20 mA/V)
    "rated_flow": 2.5e-3,        # valve flow at full spool travel, m³/s (150 L/min, App. E pump)
    "spool_saturation": True,    # spool travel (and amplifier current) limited at rated
    # Capsule seal friction: stiction holds the ram until the net force exceeds it.
    "friction": True,
    "stiction_kn": 100.0,        # breakaway force
    "coulomb_kn": 60.0,          # sliding force (below stiction: stick-slip and hysteresis)
    # Sensors and disturbances.
    "noise_um": 1.0,             # position-transducer noise, standard deviation, µm
    "eccentricity_um": 2.0,      # backup-roll eccentricity amplitude (gap), µm
    "backup_roll_ratio": 0.42,   # backup-roll turns per work-roll turn
    "entry_gauge_um": 10.0,      # entry-gauge variation, standard deviation, µm
    "hardness_pct": 1.0,         # strip hardness (flow stress) variation, standard deviation, %
    "disturbance_tau_s": 0.5,    # correlation time of the entry-gauge and hardness variations
    # Stand and strip (gaugemeter).
    "mill_modulus": 4.41e9,      # housing stretch modulus M, N/m (App. E: 450 t/mm)
    "load_t": 300.0,             # operating rolling load, tonnes
    "entry_gauge_mm": 2.5,
    "exit_gauge_mm": 2.0,        # scoilr rgauge
    "width": 1.27,               # strip width, m (scoilr rwidth)
    "tension_load_ratio": 0.5,   # rolling-load drop per newton of added strip tension
    "roll_radius": 0.25,         # work-roll radius, m
    "forward_slip": 0.05,
    "lever_arm": 0.04,           # rolling torque per newton of load, m
    # Main drive, sdrive.
    "drive_inertia": 19000.0,    # jm, kg·m²
    "drive_damping": 100.0,      # bm, N·m·s/rad
    "krv": 27500.0,              # speed-loop proportional gain, N·m per rad/s
    "krvi": 27500.0,             # speed-loop integral gain, N·m per rad
    "torque_max": 450000.0,      # torque limit up to the base speed, N·m
    "torque_gradient": 6700.0,   # torque-limit fall per rad/s above the base speed
    "torque_lag_s": 0.05,        # tcm
    "base_speed": 5.0,           # vcut, rad/s
    "torque_per_amp": 200.0,     # armature current scaling, N·m/A
    "volts_per_rad_s": 100.0,    # armature voltage per rad/s up to the base speed
    "field_amps": 18.0,          # full field current (weakened above the base speed)
    # Winders, scoilr (pay-off and take-up alike).
    "e_over_length": 2.1e10,     # Young's modulus / stand-winder distance, Pa/m
    "winder_damping": 200.0,     # rdamps, N·m per rad/s
    "tension_damping": 3.8e-9,   # rdampt, m/s per Pa
    "coil_radius": 0.4,
    "mandrel_radius": 0.36,
    "winder_inertia": 5000.0,    # motor + mandrel, kg·m²
    "winder_gear": 8.5,          # motor turns per coil turn
    # Simulation.
    "substep_s": 1.0e-3,         # longest sub-step of the position loop
}

_FLAGS = {"spool_saturation", "friction"}
# Zero switches these off; every other number must be strictly positive.
_MAY_BE_ZERO = {"noise_um", "eccentricity_um", "entry_gauge_um", "hardness_pct", "tension_load_ratio",
                "forward_slip", "stiction_kn", "coulomb_kn", "winder_damping", "tension_damping",
                "drive_damping", "torque_gradient", "damping"}

RANGE_FACTOR = 1000.0
"""A number may be at most this many times its default: beyond that it is a typo, not a mill."""


class MillParams:
    """Checked plant parameters as attributes (see :data:`DEFAULTS` for names and units).

    Args:
        values: every key of :data:`DEFAULTS`, already checked by :func:`resolve`.
    """

    def __init__(self, values: Mapping[str, float | bool]) -> None:
        self.values = dict(values)
        # Plain attributes, not a lookup hook: the plant reads them every tick.
        self.__dict__.update(self.values)
        valve_gain = self.rated_flow / (self.rated_current_ma * 1e-3)  # m³/s per A
        self.strip_modulus = self.kmill * self.mill_modulus / (self.mill_modulus - self.kmill) \
            if self.mill_modulus > self.kmill else math.inf
        """Plastic modulus Q of the strip (N/m) such that housing and strip in series give kmill."""
        self.load_n = self.load_t * TONNE_N
        """Operating rolling load (N)."""
        self.current_gain_ma_per_um = self.kgap / valve_gain * 1e-3
        """Servo-amplifier gain: mA of valve current per µm of position error (A/m · 1e-3)."""
        self.flow_um_s_per_ma = self.rated_flow / self.rated_current_ma / self.area * 1e6
        """Valve flow per mA as a capsule-velocity equivalent (µm/s per mA)."""


def resolve(raw: Mapping[str, Any], source: str) -> MillParams:
    """Merge a profile's ``[plant]`` table over the defaults and check every value.

    Raises:
        ProfileError: an unknown key, a value of the wrong type or sign, or a combination that
            cannot be simulated; ``what`` names the file and key (``mill.toml: plant.mass``).
    """
    values = dict(DEFAULTS)
    for key, value in raw.items():
        where = f"{source}: plant.{key}"
        if key not in DEFAULTS:
            raise ProfileError(where, "unknown key", f"one of {sorted(DEFAULTS)}")
        if key in _FLAGS:
            if not isinstance(value, bool):
                raise ProfileError(where, value, "true or false")
        else:
            lowest = "≥ 0" if key in _MAY_BE_ZERO else "> 0"
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ProfileError(where, value, f"a finite number {lowest}")
            if value < 0 or (value == 0 and key not in _MAY_BE_ZERO):
                raise ProfileError(where, value, f"a number {lowest}")
            if value > RANGE_FACTOR * DEFAULTS[key]:
                raise ProfileError(where, value, f"a number {lowest}, at most {RANGE_FACTOR * DEFAULTS[key]:g}")
            value = float(value)
        values[key] = value
    params = MillParams(values)
    if params.mill_modulus <= params.kmill:
        raise ProfileError(f"{source}: plant.mill_modulus", params.mill_modulus,
                           f"more than plant.kmill ({params.kmill:g} N/m): housing and strip in series give kmill")
    if params.coulomb_kn > params.stiction_kn:
        raise ProfileError(f"{source}: plant.coulomb_kn", params.coulomb_kn,
                           f"at most plant.stiction_kn ({params.stiction_kn:g})")
    if params.mandrel_radius > params.coil_radius:
        raise ProfileError(f"{source}: plant.mandrel_radius", params.mandrel_radius,
                           f"at most plant.coil_radius ({params.coil_radius:g} m)")
    if params.exit_gauge_mm >= params.entry_gauge_mm:
        raise ProfileError(f"{source}: plant.exit_gauge_mm", params.exit_gauge_mm,
                           f"less than plant.entry_gauge_mm ({params.entry_gauge_mm:g}): the stand reduces")
    if params.substep_s > 0.01:
        raise ProfileError(f"{source}: plant.substep_s", params.substep_s, "at most 0.01 s")
    return params
