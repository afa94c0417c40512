"""One hydraulic axis of the robot: analogue position loop, servo valve, cylinder, load.

An axis is two rows of numbers, its constants (``K_*``) and its state (``S_*``), and the
physics of a tick is one compiled function, `substeps`, over the three axes' rows. Why
compiled: the sub-step runs 15 times a tick (three axes, five sub-steps), and as Python it
was half the embedded node's CPU time, which the bench and the log writer share through one
interpreter lock (docs/performance.md). numba compiles the same IEEE operations in the same
order, with the C library's ``exp``, ``sin`` and ``pow`` and no fast-math. The one difference
from the plain-Python model it replaced: a square is a multiplication, where CPython's ``** 2``
calls ``pow``, which is off in the last bit for about one argument in 1,300; over 24,000 seeded
ticks the readings moved by at most 3e-12 codes and every ADC code stayed the same.

The non-linearities (valve null, flow-gain droop, square-root flow law, spool limit,
breakaway friction, end stops) have no exact transition matrix, so the sub-step integrates:
the spool lag and the pressure feedback's high-pass with their exact exponential factors,
the pressure-velocity pair semi-implicitly (pressure, then velocity with the new pressure),
which keeps the lightly damped hydraulic resonance (10–16 Hz) from gaining energy, and
position by the trapezoidal rule, which removes the half-step phase lead a plain symplectic
step gives the position loop. At the default 2 ms against 0.5 ms sub-steps the swing's
natural frequency is 0.5 Hz high and the other figures agree (README, Integration).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numba
import numpy as np

from drivers.profile import Calibration

# An axis's constants, one row of the plant's parameter array.
(K_CODES_PER_UNIT, K_CODE_AT_ZERO, K_LO, K_HI, K_GAIN, K_PF, K_OFFSET, K_QMAX, K_NULL_POS, K_NULL_NEG,
 K_NULL_WIDTH, K_KNEE, K_KNEE_ORDER, K_KNEE_ROOT, K_DISP, K_LEAK, K_COULOMB, K_BREAKAWAY, K_STRIBECK,
 K_VISCOUS, K_H, K_SPOOL_BLEND, K_SLOW_BLEND, N_CONSTANTS) = range(24)
# An axis's state and inputs, one row of the plant's state array (SI units: rad or m, Pa).
(S_X, S_V, S_P, S_SPOOL, S_P_SLOW, S_ACC, S_INERTIA, S_LOAD, S_COUPLING, S_STIFFNESS, S_SLIP, S_STUCK,
 N_STATE) = range(13)
# The power pack's terms for a sample interval, one array (set when the interval changes).
(P_RATED, P_PUMP, P_KNEE, P_PER_M3, N_SUPPLY) = range(5)
ATMOSPHERE_PA = 1.0e5


class _Field:
    """An axis attribute kept in its state row (a float64)."""

    def __init__(self, index: int) -> None:
        self.index = index

    def __get__(self, axis: HydraulicAxis, owner: type | None = None) -> float:
        return axis.state[self.index]

    def __set__(self, axis: HydraulicAxis, value: float) -> None:
        axis.state[self.index] = value


class HydraulicAxis:
    """Constants and state of an axis, in joint units (rad or m) and Pa.

    The numbers live in rows of the plant's arrays (``constants``, ``state``), which
    `substeps` advances; the attributes below read and write those rows.

    Args:
        params: the axis parameters (see ``params.AXIS_DEFAULTS``).
        cal: the feedback channel's calibration, code ↔ joint unit.
        constants: this axis's row of the plant's constants array (filled here).
        state: this axis's row of the plant's state array.

    Attributes:
        x, v: position (rad or m) and velocity (per s).
        p: load pressure across the piston, Pa (positive drives ``x`` up).
        acc: acceleration over the last sub-step (per s²).
        inertia: kg·m² or kg, set by the plant from the configuration each tick.
        load: static force or torque on the axis (gravity, centrifugal), N or N·m.
        stiffness_gain: 4·bulk modulus / oil volume, Pa/m³.
        slip_codes: potentiometer error while its gear slips (the ``spike`` fault), codes.
        stuck: the spool is frozen (the ``valve-stick`` fault).
    """

    __slots__ = ("constants", "state", "_valve_tau", "_filter_tau")

    def __init__(self, params: Mapping[str, Any], cal: Calibration, constants: np.ndarray,
                 state: np.ndarray) -> None:
        self.constants, self.state = constants, state
        k = constants
        k[K_CODES_PER_UNIT] = 1.0 / cal.slope
        k[K_CODE_AT_ZERO] = cal.to_code(0.0).item()
        lo, hi = (cal.to_value(c).item() for c in params["travel_codes"])
        k[K_LO], k[K_HI] = min(lo, hi), max(lo, hi)
        k[K_GAIN] = params["gain_per_code"]
        k[K_PF] = params["pressure_feedback_per_pa"]
        k[K_OFFSET] = params["valve_offset"]
        k[K_QMAX] = params["valve_flow_m3s"]
        k[K_NULL_POS], k[K_NULL_NEG] = params["null_gain"]
        k[K_NULL_WIDTH] = params["null_width"]
        k[K_KNEE] = params["flow_knee"]
        k[K_KNEE_ORDER] = params["flow_knee_order"]
        k[K_KNEE_ROOT] = 1.0 / params["flow_knee_order"]
        k[K_DISP] = params["displacement"]
        k[K_LEAK] = params["leakage_m3s_per_pa"]
        k[K_COULOMB] = params["coulomb"]
        k[K_BREAKAWAY] = max(params["breakaway"], params["coulomb"])
        k[K_STRIBECK] = params["stribeck_velocity"]
        k[K_VISCOUS] = params["viscous"]
        self._valve_tau, self._filter_tau = params["valve_tau_s"], params["pressure_filter_s"]
        self.set_substep(1e-3)
        self.reset(0.5 * (k[K_LO] + k[K_HI]))

    def set_substep(self, h: float) -> None:
        """Use sub-steps of ``h`` seconds from now on (exact lag factors for that step)."""
        k = self.constants
        k[K_H] = h
        k[K_SPOOL_BLEND] = 1.0 - math.exp(-h / self._valve_tau)
        k[K_SLOW_BLEND] = 1.0 - math.exp(-h / self._filter_tau)

    def reset(self, x: float) -> None:
        """At rest at ``x`` (joint units), valve centred, no load pressure, no fault."""
        s, k = self.state, self.constants
        s[S_X] = min(max(x, k[K_LO]), k[K_HI])
        s[S_V] = s[S_P] = s[S_SPOOL] = s[S_P_SLOW] = s[S_ACC] = s[S_COUPLING] = 0.0
        s[S_SLIP] = s[S_STUCK] = 0.0

    def value_of(self, code: float) -> float:
        """Joint position of a feedback code."""
        return (code - self.constants[K_CODE_AT_ZERO]) / self.constants[K_CODES_PER_UNIT]

    def settle(self) -> None:
        """Put the load pressure where it balances the current static load (start at rest)."""
        self.state[S_P] = self.state[S_P_SLOW] = -self.state[S_LOAD] / self.constants[K_DISP]

    x, v, p, acc = (_Field(i) for i in (S_X, S_V, S_P, S_ACC))
    inertia, load, stiffness_gain, slip_codes = (_Field(i) for i in (S_INERTIA, S_LOAD, S_STIFFNESS, S_SLIP))

    @property
    def stuck(self) -> bool:
        return self.state[S_STUCK] != 0.0

    @stuck.setter
    def stuck(self, value: bool) -> None:
        self.state[S_STUCK] = 1.0 if value else 0.0

@numba.njit(cache=True)
def substeps(k: np.ndarray, s: np.ndarray, commands: np.ndarray, supply_pa: float, j12: float, n_sub: int,
             supply: np.ndarray) -> float:
    """Advance the three axes (rows of ``k``, ``s``) by ``n_sub`` sub-steps; return the supply, Pa.

    Args:
        k, s: constants and state, one row per axis (swing, vertical, horizontal).
        commands: each axis's command in feedback codes.
        supply_pa: supply pressure at the valves now, Pa.
        j12: product of inertia coupling axes 1 and 2, kg·m².
        supply: the power pack's terms (``P_*``): the pump's setting, Pa; its full delivery,
            m³/s; the pressure below the setting where delivery starts to fall, Pa; the
            accumulator's pressure rise per m³ drawn in a sub-step, Pa/m³.
    """
    ps, rated_pa = supply_pa, supply[P_RATED]
    for _ in range(n_sub):
        s[0, S_COUPLING], s[1, S_COUPLING] = j12 * s[1, S_ACC], j12 * s[0, S_ACC]
        demand = _advance(k[0], s[0], commands[0], ps, rated_pa)
        demand = demand + _advance(k[1], s[1], commands[1], ps, rated_pa)
        demand = demand + _advance(k[2], s[2], commands[2], ps, rated_pa)
        # Pressure-compensated pump: full delivery below the knee, none at the setting.
        delivery = supply[P_PUMP] * min(1.0, max(0.0, (rated_pa - ps) / supply[P_KNEE]))
        ps = max(ATMOSPHERE_PA, ps + supply[P_PER_M3] * (delivery - demand))
    return ps


@numba.njit(cache=True)
def feedback_code(k: np.ndarray, x: float) -> float:
    """Feedback code (unrounded) of joint position ``x`` on the axis with constants ``k``."""
    return k[K_CODE_AT_ZERO] + x * k[K_CODES_PER_UNIT]


@numba.njit(cache=True)
def _advance(k: np.ndarray, s: np.ndarray, command_code: float, supply_pa: float, rated_pa: float) -> float:
    """One sub-step of an axis's loop and mechanics; returns the flow drawn from supply, m³/s."""
    h, x, v, p = k[K_H], s[S_X], s[S_V], s[S_P]
    # The analogue loop compares the DAC voltage with the potentiometer, gear slip included.
    error = command_code - (feedback_code(k, x) + s[S_SLIP])
    p_slow = s[S_P_SLOW] = s[S_P_SLOW] + (p - s[S_P_SLOW]) * k[K_SLOW_BLEND]
    demand = k[K_GAIN] * error + k[K_OFFSET] - k[K_PF] * (p - p_slow)
    demand = 1.0 if demand > 1.0 else (-1.0 if demand < -1.0 else demand)
    spool = s[S_SPOOL]
    if s[S_STUCK] == 0.0:
        spool = s[S_SPOOL] = spool + (demand - spool) * k[K_SPOOL_BLEND]
    # Null region: flow gain between null_neg and null_pos of nominal, fading with opening
    # (beyond 10 widths the correction is below 5e-5 and is skipped).
    null = k[K_NULL_WIDTH]
    if spool >= 0.0:
        shaped = spool * (1.0 + (k[K_NULL_POS] - 1.0) * math.exp(-spool / null)) if spool < 10.0 * null else spool
        drop = supply_pa - p
    else:
        shaped = spool * (1.0 + (k[K_NULL_NEG] - 1.0) * math.exp(spool / null)) if spool > -10.0 * null else spool
        drop = supply_pa + p
    knee = k[K_KNEE]
    if knee != math.inf:
        # Flow gain droops at large openings (flow saturation of the ports): gently for a
        # low order, to a hard limit for a high one.
        shaped = shaped / (1.0 + abs(shaped / knee) ** k[K_KNEE_ORDER]) ** k[K_KNEE_ROOT]
    flow = k[K_QMAX] * shaped * math.sqrt(drop / rated_pa) if drop > 0.0 else 0.0
    disp = k[K_DISP]
    p = s[S_P] = p + h * s[S_STIFFNESS] * (flow - disp * v - k[K_LEAK] * p)
    force = disp * p + s[S_LOAD] - k[K_VISCOUS] * v - s[S_COUPLING]
    if v == 0.0 and abs(force) <= k[K_BREAKAWAY]:
        s[S_ACC] = 0.0  # stuck: seal friction holds the load
        return abs(flow)
    # Seal friction falls from breakaway to Coulomb as the rod speeds up (Stribeck): the
    # source of stick-slip judder at low speed.
    speed = abs(v)
    friction = k[K_COULOMB]
    stribeck = k[K_STRIBECK]
    if speed < 10.0 * stribeck:
        friction += (k[K_BREAKAWAY] - friction) * math.exp(-speed / stribeck)
    if v < 0.0 or (v == 0.0 and force < 0.0):
        friction = -friction
    v_new = v + h * (force - friction) / s[S_INERTIA]
    if v != 0.0 and (v > 0.0) != (v_new > 0.0):
        v_new = 0.0  # friction stops the axis inside the step rather than reversing it
    x += 0.5 * h * (v + v_new)  # trapezoidal: no half-step lead of x over v
    lo, hi = k[K_LO], k[K_HI]
    if x <= lo or x >= hi:
        x = lo if x <= lo else hi
        v_new = 0.0
    s[S_ACC] = (v_new - v) / h
    s[S_V], s[S_X] = v_new, x
    return abs(flow)
