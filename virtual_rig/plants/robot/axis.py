"""One hydraulic axis of the robot: analogue position loop, servo valve, cylinder, load.

The sub-step is plain-float Python on purpose: with three axes and five sub-steps a tick,
numpy's per-call overhead on 3-element arrays costs more than the arithmetic, and the
non-linearities (valve null, flow-gain droop, square-root flow law, spool limit, breakaway
friction, end stops) have no exact transition matrix anyway. The spool lag and the pressure
feedback's high-pass use their exact exponential factors; the pressure-velocity pair is
integrated semi-implicitly (pressure, then velocity with the new pressure), which keeps the
lightly damped hydraulic resonance (10–16 Hz) from gaining energy, and position by the
trapezoidal rule, which removes the half-step phase lead a plain symplectic step gives the
position loop. At the default 2 ms against 0.5 ms sub-steps the swing's natural frequency is
0.5 Hz high and the other figures agree (README, Integration).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from drivers.profile import Calibration


class HydraulicAxis:
    """State and one-sub-step physics of an axis, in joint units (rad or m) and Pa.

    Args:
        params: the axis parameters (see ``params.AXIS_DEFAULTS``).
        cal: the feedback channel's calibration, code ↔ joint unit.
        h: sub-step, s.

    Attributes:
        x, v: position (rad or m) and velocity (per s).
        p: load pressure across the piston, Pa (positive drives ``x`` up).
        spool: valve opening, fraction of full stroke (−1..1).
        inertia: kg·m² or kg, set by the plant from the configuration each tick.
        load: static force or torque on the axis (gravity, centrifugal), N or N·m.
        coupling: inertial reaction of the other coupled axis, N·m.
        stiffness_gain: 4·bulk modulus / oil volume, Pa/m³.
        slip_codes: potentiometer error while its gear slips (the ``spike`` fault), codes.
        stuck: the spool is frozen (the ``valve-stick`` fault).
    """

    __slots__ = (
        "x", "v", "p", "spool", "p_slow", "acc", "inertia", "load", "coupling", "stiffness_gain",
        "slip_codes", "stuck", "_codes_per_unit", "_code_at_zero", "_lo", "_hi", "_gain", "_pf",
        "_offset", "_valve_tau", "_filter_tau", "_spool_blend", "_slow_blend", "_qmax", "_null_pos",
        "_null_neg", "_null_width", "_knee", "_knee_order", "_knee_root", "_disp", "_leak", "_coulomb", "_breakaway", "_stribeck", "_viscous", "_h",
    )

    def __init__(self, params: Mapping[str, Any], cal: Calibration, h: float) -> None:
        self._codes_per_unit = 1.0 / cal.slope
        self._code_at_zero = cal.to_code(0.0).item()
        lo, hi = (cal.to_value(c).item() for c in params["travel_codes"])
        self._lo, self._hi = min(lo, hi), max(lo, hi)
        self._gain = params["gain_per_code"]
        self._pf = params["pressure_feedback_per_pa"]
        self._offset = params["valve_offset"]
        self._valve_tau = params["valve_tau_s"]
        self._filter_tau = params["pressure_filter_s"]
        self._qmax = params["valve_flow_m3s"]
        self._null_pos, self._null_neg = params["null_gain"]
        self._null_width = params["null_width"]
        self._knee = params["flow_knee"]
        self._knee_order = params["flow_knee_order"]
        self._knee_root = 1.0 / self._knee_order
        self._disp = params["displacement"]
        self._leak = params["leakage_m3s_per_pa"]
        self._coulomb = params["coulomb"]
        self._breakaway = max(params["breakaway"], params["coulomb"])
        self._stribeck = params["stribeck_velocity"]
        self._viscous = params["viscous"]
        self.set_substep(h)
        self.inertia = 1.0
        self.load = 0.0
        self.coupling = 0.0
        self.stiffness_gain = 0.0
        self.reset(0.5 * (self._lo + self._hi))

    def set_substep(self, h: float) -> None:
        """Use sub-steps of ``h`` seconds from now on (exact lag factors for that step)."""
        self._h = h
        self._spool_blend = 1.0 - math.exp(-h / self._valve_tau)
        self._slow_blend = 1.0 - math.exp(-h / self._filter_tau)

    def reset(self, x: float) -> None:
        """At rest at ``x`` (joint units), valve centred, no load pressure."""
        self.x = min(max(x, self._lo), self._hi)
        self.v, self.p, self.spool, self.p_slow, self.acc = 0.0, 0.0, 0.0, 0.0, 0.0
        self.slip_codes = 0.0
        self.stuck = False

    def code_of(self, x: float) -> float:
        """Feedback code (unrounded) of a joint position."""
        return self._code_at_zero + x * self._codes_per_unit

    def value_of(self, code: float) -> float:
        """Joint position of a feedback code."""
        return (code - self._code_at_zero) / self._codes_per_unit

    def settle(self) -> None:
        """Put the load pressure where it balances the current static load (start at rest)."""
        self.p = self.p_slow = -self.load / self._disp

    def advance(self, command_code: float, supply_pa: float, supply_rated_pa: float) -> float:
        """One sub-step of the loop and the mechanics; returns the flow drawn from supply, m³/s."""
        # State in locals: this runs 15 times a tick, and attribute reads are most of its cost.
        h, x, v, p = self._h, self.x, self.v, self.p
        # The analogue loop compares the DAC voltage with the potentiometer, gear slip included.
        error = command_code - (self._code_at_zero + x * self._codes_per_unit + self.slip_codes)
        p_slow = self.p_slow = self.p_slow + (p - self.p_slow) * self._slow_blend
        demand = self._gain * error + self._offset - self._pf * (p - p_slow)
        demand = 1.0 if demand > 1.0 else (-1.0 if demand < -1.0 else demand)
        s = self.spool
        if not self.stuck:
            s = self.spool = s + (demand - s) * self._spool_blend
        # Null region: flow gain between null_neg and null_pos of nominal, fading with opening
        # (beyond 10 widths the correction is below 5e-5 and is skipped).
        null = self._null_width
        if s >= 0.0:
            shaped = s * (1.0 + (self._null_pos - 1.0) * math.exp(-s / null)) if s < 10.0 * null else s
            drop = supply_pa - p
        else:
            shaped = s * (1.0 + (self._null_neg - 1.0) * math.exp(s / null)) if s > -10.0 * null else s
            drop = supply_pa + p
        knee = self._knee
        if knee != math.inf:
            # Flow gain droops at large openings (flow saturation of the ports): gently for a
            # low order, to a hard limit for a high one.
            shaped = shaped / (1.0 + abs(shaped / knee) ** self._knee_order) ** self._knee_root
        flow = self._qmax * shaped * math.sqrt(drop / supply_rated_pa) if drop > 0.0 else 0.0
        disp = self._disp
        p = self.p = p + h * self.stiffness_gain * (flow - disp * v - self._leak * p)
        force = disp * p + self.load - self._viscous * v - self.coupling
        if v == 0.0 and abs(force) <= self._breakaway:
            self.acc = 0.0  # stuck: seal friction holds the load
            return abs(flow)
        # Seal friction falls from breakaway to Coulomb as the rod speeds up (Stribeck): the
        # source of stick-slip judder at low speed.
        speed = abs(v)
        friction = self._coulomb
        stribeck = self._stribeck
        if speed < 10.0 * stribeck:
            friction += (self._breakaway - friction) * math.exp(-speed / stribeck)
        if v < 0.0 or (v == 0.0 and force < 0.0):
            friction = -friction
        v_new = v + h * (force - friction) / self.inertia
        if v != 0.0 and (v > 0.0) != (v_new > 0.0):
            v_new = 0.0  # friction stops the axis inside the step rather than reversing it
        x += 0.5 * h * (v + v_new)  # trapezoidal: no half-step lead of x over v
        if x <= self._lo or x >= self._hi:
            x = self._lo if x <= self._lo else self._hi
            v_new = 0.0
        self.acc = (v_new - v) / h
        self.v, self.x = v_new, x
        return abs(flow)
