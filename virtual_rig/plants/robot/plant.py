"""The three-axis hydraulic robot (Vernon's Hall "Little Giant"), SPEC §5.1.

Per axis: an analogue proportional position loop (with high-passed load-pressure feedback on
axes 1 and 2) drives a flow-control servo valve into a cylinder moving the axis' load. The
axes share one power pack whose pressure sags when their total flow exceeds the pump
(power coupling); axes 1 and 2 are also coupled through a product of inertia. Inertia and
gravity follow the configuration (vertical angle, horizontal reach) and the payload. The
oil's entrained air lowers the bulk modulus as the oil warms over a session.

Joint conventions: axis 1 swing angle (rad) about the vertical; axis 2 vertical angle (rad)
from the downward vertical, so π/2 is a level arm and a growing angle lifts it against gravity
(table 6.14's rise lifts the arm, its fall is gravity-aided: Vernon ch. 8.4.4 has axes 1 and 2
saturating on the rise while axis 3 "draws flow at a lower pressure"); axis 3 the reach (m)
from the pivot along the arm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from drivers.errors import ProfileError
from drivers.profile import MUX_CHANNELS, RigProfile
from virtual_rig.plants.robot.axis import HydraulicAxis
from virtual_rig.plants.robot.faults import FAULTS, ArmedFault, parse_fault
from virtual_rig.plants.robot.params import AXES, resolve

GRAVITY = 9.81
_ATMOSPHERE_PA = 1.0e5
_BLOCK = 4096  # ticks of pre-drawn noise: one numpy call per block, not per tick


class RobotPlant:
    """Codes in, potentiometer readings out, for the three major axes.

    Args:
        profile: a robot profile: DAC channels 0..2 with feedback ADC channels (the axes in
            order swing, vertical, horizontal) and a ``[plant]`` table (see ``params``).
        rng: seeded generator for sensor noise, drift and random fault firing.

    Attributes:
        axes: the three `HydraulicAxis` states (swing, vertical, horizontal).
        supply_pa: supply pressure at the valves now, Pa.
        time_s: simulated time since reset, s (drives the oil warm-up).

    Raises:
        ProfileError: a profile with fewer than three axes or a bad ``[plant]`` key.
    """

    def __init__(self, profile: RigProfile, rng: np.random.Generator) -> None:
        axes = profile.axes
        if len(axes) < 3:
            raise ProfileError(f"{profile.source}: dac", len(axes), "three DAC channels with feedback (the axes)")
        self._glob, self._axis_params = resolve(profile.plant_params, profile.source)
        self._mux = [adc.mux for _, adc in axes[:3]]
        # DAC and feedback share 12-bit units on the shipped profile; a user profile may not.
        self._dac_map = [(dac.cal.slope / adc.cal.slope, adc.cal.to_code(dac.cal.to_value(0.0)).item())
                         for dac, adc in axes[:3]]
        self._start_codes = [dac.safe_code for dac, _ in axes[:3]]
        self._interval_s = -1.0
        self._n_sub = 0
        self.axes = [HydraulicAxis(self._axis_params[name], adc.cal, 1e-3)
                     for name, (_, adc) in zip(AXES, axes[:3])]
        self._fault_seed = int(rng.integers(2**62))
        self._rng = rng
        self._seed_state = rng.bit_generator.state
        self._armed: list[ArmedFault] = []
        self._out = np.zeros(MUX_CHANNELS)
        # Per axis: state, feedback MUX input, pot offset and noise (codes), read every tick.
        self._sensors = [(axis, mux, self._axis_params[name]["offset_codes"], self._axis_params[name]["noise_codes"])
                         for axis, mux, name in zip(self.axes, self._mux, AXES)]
        self.reset()

    def reset(self) -> None:
        """At rest at the DAC safe codes, loads balanced, cold oil, noise restarted, faults cleared."""
        self._rng.bit_generator.state = self._seed_state
        self._fault_rng = np.random.default_rng(self._fault_seed)
        self._armed.clear()
        self._counts = dict.fromkeys(FAULTS, 0)
        self._active: list[tuple[ArmedFault, int]] = []
        self._tick = 0
        self.time_s = 0.0
        self.supply_pa = self._glob["supply_pa"]
        self._drift = [0.0, 0.0, 0.0]
        self._block_row = _BLOCK
        for axis, code, (gain, shift) in zip(self.axes, self._start_codes, self._dac_map):
            axis.reset(axis.value_of(gain * code + shift))
        self._update_configuration()
        for axis in self.axes:
            axis.settle()

    def _update_configuration(self) -> None:
        """Inertia, gravity and stiffness for the current pose, payload and oil temperature."""
        g, (a1, a2, a3) = self._glob, self.axes
        p1, p2, p3 = (self._axis_params[name] for name in AXES)
        payload = g["payload_kg"]
        s2, c2 = math.sin(a2.x), math.cos(a2.x)
        reach = a3.x
        slide_cg = reach + p3["cg_m"]
        # Moments of the arm, slide and payload about the shoulder (kg·m and kg·m²).
        moment = p2["mass_kg"] * p2["cg_m"] + p3["mass_kg"] * slide_cg + payload * reach
        second = p2["mass_kg"] * p2["cg_m"] ** 2 + p3["mass_kg"] * slide_cg**2 + payload * reach**2
        a1.inertia = p1["inertia_kgm2"] + second * s2 * s2
        a2.inertia = p2["inertia_kgm2"] + second
        a3.inertia = p3["mass_kg"] + payload
        a2.load = -GRAVITY * moment * s2
        a3.load = a3.inertia * (GRAVITY * c2 + reach * (a2.v**2 + (a1.v * s2) ** 2))
        self._j12 = g["coupling_12"] * math.sqrt(a1.inertia * a2.inertia)
        warm = 1.0 - math.exp(-self.time_s / g["oil_warmup_s"])
        mean_abs_pa = _ATMOSPHERE_PA + 0.5 * self.supply_pa
        for axis, name in zip(self.axes, AXES):
            p = self._axis_params[name]
            air = p["air_fraction"] * (1.0 + g["warm_air_gain"] * warm)
            bulk = g["oil_bulk_pa"] / (1.0 + air * g["oil_bulk_pa"] / mean_abs_pa)
            axis.stiffness_gain = 4.0 * bulk / p["volume_m3"]

    def bulk_modulus_pa(self, axis: int) -> float:
        """Effective bulk modulus of an axis' oil now (entrained air, oil temperature), Pa."""
        return self.axes[axis].stiffness_gain * self._axis_params[AXES[axis]]["volume_m3"] / 4.0

    def step(self, dac_codes: np.ndarray, interval_s: float) -> np.ndarray:
        """Hold ``dac_codes`` for ``interval_s`` in ≤ ``max_substep_s`` sub-steps; return MUX inputs.

        Args:
            dac_codes: int array (4,), DAC codes; channels 0..2 command axes 1..3.
            interval_s: sample interval, s.

        Returns:
            float array (32,), codes: each axis' potentiometer on its feedback MUX input
            (noise, spikes, offset and drift included), zero elsewhere.
        """
        if interval_s != self._interval_s:
            self._set_interval(interval_s)
        if self._armed or self._active:
            self._fire_faults()
        a1, a2, a3 = self.axes
        (g1, s1), (g2, s2), (g3, s3) = self._dac_map
        d1, d2, d3 = dac_codes[:3].tolist()
        c1, c2, c3 = g1 * d1 + s1, g2 * d2 + s2, g3 * d3 + s3
        self._update_configuration()
        g = self._glob
        rated, j12, h = g["supply_pa"], self._j12, self._interval_s / self._n_sub
        pump, knee = g["pump_flow_m3s"], g["pump_droop"] * rated
        per_pa = h / g["accumulator_m3_per_pa"]
        ps = self.supply_pa
        for _ in range(self._n_sub):
            a1.coupling, a2.coupling = j12 * a2.acc, j12 * a1.acc
            demand = a1.advance(c1, ps, rated) + a2.advance(c2, ps, rated) + a3.advance(c3, ps, rated)
            # Pressure-compensated pump: full delivery below the knee, none at the setting.
            delivery = pump * min(1.0, max(0.0, (rated - ps) / knee))
            ps = max(_ATMOSPHERE_PA, ps + per_pa * (delivery - demand))
        self.supply_pa = ps
        self.time_s += self._interval_s
        self._tick += 1
        return self._read()

    def _set_interval(self, interval_s: float) -> None:
        self._n_sub = max(1, math.ceil(interval_s / self._glob["max_substep_s"] - 1e-9))
        self._interval_s = interval_s
        for axis in self.axes:
            axis.set_substep(interval_s / self._n_sub)

    def _read(self) -> np.ndarray:
        if self._block_row == _BLOCK:
            self._gauss = self._rng.standard_normal((_BLOCK, 6)).tolist()
            self._uniform = self._rng.random((_BLOCK, 3)).tolist()
            self._block_row = 0
        gauss, uniform = self._gauss[self._block_row], self._uniform[self._block_row]
        self._block_row += 1
        g = self._glob
        walk = g["drift_codes_per_sqrt_s"] * math.sqrt(self._interval_s)
        rate, spike = g["noise_spike_rate"], g["noise_spike_codes"]
        out, drift = self._out, self._drift
        for i, (axis, mux, offset, noise) in enumerate(self._sensors):
            drift[i] += walk * gauss[3 + i]
            u = uniform[i]
            glitch = spike if u < 0.5 * rate else (-spike if u < rate else 0.0)
            out[mux] = axis.code_of(axis.x) + axis.slip_codes + offset + drift[i] + noise * gauss[i] + glitch
        return out.copy()

    def inject_fault(self, name: str, params: Mapping[str, Any]) -> None:
        """Arm ``"spike"`` (slipping potentiometer gear) or ``"valve-stick"`` (see ``faults``).

        Raises:
            drivers.errors.BadValue: unknown fault name or parameter.
        """
        self._armed.append(parse_fault(name, params))

    def fault_counts(self) -> dict[str, int]:
        """How many times each plant fault has fired since reset."""
        return dict(self._counts)

    def active_faults(self) -> frozenset[str]:
        """The plant faults that shaped the sample of the last `step` (for the node's bookkeeping)."""
        return frozenset(fault.name for fault, _ in self._active)

    def _fire_faults(self) -> None:
        still = []
        for fault, left in self._active:
            if left > 1:
                still.append((fault, left - 1))
            else:
                self._apply(fault, on=False)
        self._active = still
        for fault in self._armed:
            fires = (fault.tick == self._tick if fault.tick is not None
                     else self._fault_rng.random() < fault.rate)
            busy = any(f.name == fault.name and f.axis == fault.axis for f, _ in self._active)
            if fires and not busy:
                self._apply(fault, on=True)
                self._active.append((fault, fault.ticks))
                self._counts[fault.name] += 1

    def _apply(self, fault: ArmedFault, on: bool) -> None:
        axis = self.axes[fault.axis]
        if fault.name == "spike":
            axis.slip_codes = fault.size if on else 0.0
        else:
            axis.stuck = on
