"""The simulated mill stand behind a virtual DAQ node: AGC position loop, drive, winders, strip.

One sample interval, in order: decode the four references from the DAC codes; draw this
interval's transducer noise and advance the entry-gauge and hardness variations (first-order
Gauss–Markov, exact discretisation); advance the main drive and both winders against the last
rolling torque and strip speeds; turn eccentricity, entry gauge, hardness and tension into a
force on the capsule ram; advance the position loop; then compute load, gauge, speeds and
tensions and write every channel the profile names, in ADC code units.

Strip and stand (static, massless springs)::

    ΔP  = kmill·(x − e) + β·D,   β = M/(M+Q),   D = P₀·κ + Q·ΔH − c_T·ΔT    rolling load change
    Δh  = −x + e + ΔP/M                                                   exit-gauge change
    gaugemeter = −x + ΔP/M       (it cannot see the eccentricity e)

with x the capsule position (closing the gap), e the roll eccentricity, κ the relative hardness
change, ΔH the entry-gauge change, ΔT the change of the summed tensions, M the housing modulus
and Q the strip's plastic modulus (housing and strip in series make modbld's kmill). The ram
feels ``kmill·e − β·D`` as an external force.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from drivers.errors import BadValue, ProfileError
from drivers.fault_spec import FaultSpec
from drivers.profile import CODE_MAX, CODE_MIN, RigProfile
from virtual_rig.faults import Trigger

from .channels import ADC_SIGNALS, ChannelMap
from .drive import MainDrive, Winder
from .loop import X, PositionLoop
from .params import TONNE_N, MillParams, resolve

LIVE_KEYS = ("kgap", "valve_wn_hz", "valve_zeta", "bulk_modulus", "kmill", "oil_volume", "damping", "mass")
"""Position-loop parameters a ``plant-change`` fault may change mid-run."""
_QUANTITIES = {name: i for i, name in enumerate(ADC_SIGNALS)}
_NOISE_BLOCK = 4096  # normals drawn at a time: three per tick (transducer, entry gauge, hardness)


class MillPlant:
    """Groves's cold-mill stand: the `Plant` of profile ``mill``.

    Args:
        profile: the rig profile (channels after App. D, parameters in ``[plant]``).
        rng: seeded generator for sensor noise and disturbances; plant faults draw from a
            child of it, so arming a fault never changes the noise sequence.

    Raises:
        ProfileError: a bad ``[plant]`` key or value, or channels the plant cannot serve.
    """

    def __init__(self, profile: RigProfile, rng: np.random.Generator) -> None:
        self.params = p = resolve(profile.plant_params, profile.source)
        self.channels = ChannelMap(profile)
        self._source = profile.source
        self._index = np.array([_QUANTITIES[n] for n in self.channels.names], dtype=np.int64)
        self._safe_values = self.channels.dac_values(profile.safe_codes.astype(float))
        self._check_ranges()
        self.loop = PositionLoop(p)
        self.drive = MainDrive(p)
        self.payoff = Winder(p, p.entry_gauge_mm * 1e-3, take_up=False)
        self.takeup = Winder(p, p.exit_gauge_mm * 1e-3, take_up=True)
        self._beta = p.kmill / p.strip_modulus
        self._rng = rng
        self._seed_state = rng.bit_generator.state
        (self._fault_seed,) = rng.spawn(1)
        self._fault_seed_state = self._fault_seed.bit_generator.state
        self._spikes: list[tuple[Trigger, int, float]] = []
        self._sticks: list[tuple[Trigger, int]] = []
        self._changes: list[tuple[Trigger, MillParams]] = []
        self.reset()

    # ------------------------------------------------------------------ Plant protocol
    def reset(self) -> None:
        """Steady rolling at the references of the profile's safe codes, the same noise again.

        Armed faults stay armed; their triggers and counts restart.
        """
        p = self.params
        self._rng.bit_generator.state = self._seed_state
        self._fault_seed.bit_generator.state = self._fault_seed_state
        self._noise = self._rng.standard_normal((_NOISE_BLOCK, 3)).tolist()
        self._noise_row = 0
        self._tick = -1  # the first step after reset samples tick 0
        self._stuck_until = 0
        self._active: frozenset[str] = frozenset()
        self._counts = {"spike": 0, "valve-stick": 0, "plant-change": 0}
        self._spikes = [(Trigger(t.spec, self._fault_seed, {"size", "channel"}), m, s) for t, m, s in self._spikes]
        self._sticks = [(Trigger(t.spec, self._fault_seed, {"ticks", "channel"}), n) for t, n in self._sticks]
        self._changes = [(Trigger(t.spec, self._fault_seed, set(LIVE_KEYS)), c) for t, c in self._changes]
        if self.loop.p is not self.params:  # a plant-change fired: back to the profile's loop
            self.loop = PositionLoop(self.params)
        self.loop.reset()
        self.entry_dev_um = 0.0
        self.hardness_dev = 0.0
        self.ecc_phase = 0.0
        _, speed_ref, left_ref, right_ref = self._safe_values
        roll_speed = speed_ref / 60.0 / p.roll_radius
        exit_speed = roll_speed * p.roll_radius * (1 + p.forward_slip)
        self.payoff.settle(exit_speed * p.exit_gauge_mm / p.entry_gauge_mm, left_ref * 1e3)
        self.takeup.settle(exit_speed, right_ref * 1e3)
        self._tension0 = self.payoff.tension_n + self.takeup.tension_n
        self.load_dev_n = 0.0
        self.drive.settle(roll_speed, self._rolling_torque())
        self.exit_dev_um = 0.0
        self.ref_um, self.speed_ref = self._safe_values[0], speed_ref
        self.entry_speed = exit_speed * p.exit_gauge_mm / p.entry_gauge_mm
        self._write_values(0.0, 0.0)

    def step(self, dac_codes: np.ndarray, interval_s: float) -> np.ndarray:
        """Hold the four references for ``interval_s`` seconds, then sample every channel.

        Args:
            dac_codes: int array (4,): position reference, speed reference, left and right
                tension references, in DAC codes.
            interval_s: sample interval (s), positive.

        Returns:
            float array (32,) of MUX inputs in ADC code units, unrounded and unclamped.
        """
        if not interval_s > 0:
            raise BadValue("interval_s", interval_s, "a positive sample interval in seconds")
        p = self.params
        self._tick += 1
        ref_um, speed_ref, left_ref, right_ref = self.channels.dac_values(dac_codes).tolist()
        self.ref_um, self.speed_ref = ref_um, speed_ref
        noise = self._next_normals()
        decay = math.exp(-interval_s / p.disturbance_tau_s)
        kick = math.sqrt(1.0 - decay * decay)
        self.entry_dev_um = decay * self.entry_dev_um + kick * p.entry_gauge_um * noise[1]
        self.hardness_dev = decay * self.hardness_dev + kick * p.hardness_pct * 1e-2 * noise[2]
        noise_um = p.noise_um * noise[0]

        exit_speed = self.drive.speed * p.roll_radius * (1 + p.forward_slip)
        gauge = p.exit_gauge_mm + self.exit_dev_um * 1e-3
        self.entry_speed = exit_speed * gauge / (p.entry_gauge_mm + self.entry_dev_um * 1e-3)
        self.payoff.advance(self.entry_speed, left_ref * 1e3, interval_s)
        self.takeup.advance(exit_speed, right_ref * 1e3, interval_s)
        self.drive.advance(speed_ref / 60.0 / p.roll_radius, self._rolling_torque(), interval_s)

        self.ecc_phase = (self.ecc_phase + self.drive.speed * p.backup_roll_ratio * interval_s) % (2 * math.pi)
        ecc_um = p.eccentricity_um * math.sin(self.ecc_phase)
        tension_dev = self.payoff.tension_n + self.takeup.tension_n - self._tension0
        strip_force = (p.load_n * self.hardness_dev + p.strip_modulus * self.entry_dev_um * 1e-6
                       - p.tension_load_ratio * tension_dev)
        ram_force = p.kmill * ecc_um * 1e-6 - self._beta * strip_force
        for trigger, changed in self._changes:
            if trigger.fires(self._tick):
                self.loop.retune(changed)
                self._counts["plant-change"] += 1
        self.loop.advance(ref_um, noise_um, ram_force, interval_s, spool_frozen=self._valve_stuck())

        x = self.loop.zu[X].item()
        self.load_dev_n = p.kmill * (x - ecc_um) * 1e-6 + self._beta * strip_force
        self.exit_dev_um = -x + ecc_um + self.load_dev_n / p.mill_modulus * 1e6
        self._write_values(noise_um, ecc_um)
        out = self.channels.blank.copy()
        out[self.channels.mux] = self.channels.offset + self.channels.gain * self._values[self._index]
        spiked = False
        for trigger, mux, size in self._spikes:
            if trigger.fires(self._tick):
                out[mux] += size
                self._counts["spike"] += 1
                spiked = True
        self._active = frozenset(name for name, on in (("spike", spiked), ("valve-stick", self._tick < self._stuck_until))
                                 if on)
        return out

    def inject_fault(self, name: str, params: Mapping[str, Any]) -> None:
        """Arm a plant fault.

        ``spike``: a sensor spike of ``size`` codes (default 40) on MUX input ``channel``
        (default the TRUPOS transducer) for one tick, at ``rate`` per tick, once at ``tick``
        or ``every`` N ticks. ``valve-stick``: the servo-valve spool (``channel`` 0, the only
        valve) freezes for ``ticks`` ticks (default 20) when triggered the same way.
        ``plant-change``: from the trigger on, the position loop runs with new values of keys
        of :data:`LIVE_KEYS` (e.g. ``kgap=50,tick=800``), its state carried over; a reset
        goes back to the profile's values.
        Ticks count the plant's steps since reset from 0, the node's scan ticks: the virtual
        node samples tick 0 with one step before its clock starts.

        Raises:
            BadValue: an unknown fault or parameter, or a parameter out of range.
        """
        params = dict(params)
        if name == "spike":
            trigger = Trigger(FaultSpec(name, params), self._fault_seed, {"size", "channel"})
            self._need_trigger(name, params)
            mux = self._spike_channel(params.get("channel", "TRUPOS"))
            size = params.get("size", 40.0)
            if isinstance(size, bool) or not isinstance(size, (int, float)) or not math.isfinite(size):
                raise BadValue("fault 'spike' size", size, "a finite number of codes")
            self._spikes.append((trigger, mux, float(size)))
        elif name == "valve-stick":
            trigger = Trigger(FaultSpec(name, params), self._fault_seed, {"ticks", "channel"})
            self._need_trigger(name, params)
            if params.get("channel", 0) != 0:
                raise BadValue("fault 'valve-stick' channel", params["channel"], "0 (the capsule servo valve)")
            ticks = params.get("ticks", 20)
            if isinstance(ticks, bool) or not isinstance(ticks, (int, float)) or ticks < 1 or ticks != int(ticks):
                raise BadValue("fault 'valve-stick' ticks", ticks, "a whole number of ticks ≥ 1")
            self._sticks.append((trigger, int(ticks)))
        elif name == "plant-change":
            trigger = Trigger(FaultSpec(name, params), self._fault_seed, set(LIVE_KEYS))
            self._need_trigger(name, params)
            changes = {k: v for k, v in params.items() if k in LIVE_KEYS}
            if not changes:
                raise BadValue("fault 'plant-change' parameters", sorted(params), f"at least one of {list(LIVE_KEYS)}")
            self._changes.append((trigger, resolve({**self.params.values, **changes}, "fault 'plant-change'")))
        else:
            raise BadValue("fault", name,
                           "a node-level fault or one of the mill's: 'spike', 'valve-stick', 'plant-change'")

    def fault_counts(self) -> dict[str, int]:
        """How many spikes were added and how many valve-stick episodes began since reset."""
        return dict(self._counts)

    def active_faults(self) -> frozenset[str]:
        """The plant faults that shaped the sample of the last `step` (for the node's bookkeeping)."""
        return self._active

    # ------------------------------------------------------------------ internals
    def _check_ranges(self) -> None:
        """Limits and operating values must read inside the ADC range of the channel that shows them."""
        p = self.params
        for key, channel, values in (("rated_current_ma", "SERVOI", (-p.rated_current_ma, p.rated_current_ma)),
                                     ("load_t", "LOAD", (p.load_t,))):
            if channel not in self.channels.by_name:
                continue
            codes = [self.channels.code(channel, v) for v in values]
            if not all(CODE_MIN <= c <= CODE_MAX for c in codes):
                raise ProfileError(f"{self._source}: plant.{key}", getattr(p, key),
                                   f"a value channel {channel} can read (codes {CODE_MIN}..{CODE_MAX}, "
                                   f"here {min(codes):.0f}..{max(codes):.0f})")

    def _need_trigger(self, name: str, params: Mapping[str, Any]) -> None:
        if not {"rate", "tick", "every"} & set(params):
            raise BadValue(f"fault {name!r} trigger", sorted(params), "one of rate=P, tick=N, every=N")

    def _spike_channel(self, channel: object) -> int:
        if isinstance(channel, str) and channel in self.channels.by_name:
            return self.channels.by_name[channel][0]
        muxes = sorted(int(m) for m in self.channels.mux)
        if isinstance(channel, (int, float)) and not isinstance(channel, bool) and channel in muxes:
            return int(channel)
        raise BadValue("fault 'spike' channel", channel, f"a MUX input of the profile {muxes} or a channel name")

    def _valve_stuck(self) -> bool:
        for trigger, ticks in self._sticks:
            if trigger.fires(self._tick):
                self._counts["valve-stick"] += 1
                self._stuck_until = max(self._stuck_until, self._tick + ticks)
        return self._tick < self._stuck_until

    def _next_normals(self) -> list[float]:
        if self._noise_row == _NOISE_BLOCK:
            self._noise = self._rng.standard_normal((_NOISE_BLOCK, 3)).tolist()
            self._noise_row = 0
        row = self._noise[self._noise_row]
        self._noise_row += 1
        return row

    def _rolling_torque(self) -> float:
        """Torque the strip asks of the main drive (N·m): load × lever arm, less net tension pull."""
        p = self.params
        net_pull = self.takeup.tension_n - self.payoff.tension_n
        return (p.load_n + self.load_dev_n) * p.lever_arm - net_pull * p.roll_radius

    def _write_values(self, noise_um: float, ecc_um: float) -> None:
        """Every quantity of :data:`ADC_SIGNALS`, in its order and unit, into ``self._values``."""
        p, d = self.params, self.drive
        x = self.loop.zu[X].item()
        roll_speed_mpm = d.speed * p.roll_radius * 60.0
        field = p.field_amps * min(1.0, p.base_speed / max(abs(d.speed), 1e-9))
        rpm = 60.0 / (2 * math.pi) * p.winder_gear
        left, right = self.payoff.state.tolist(), self.takeup.state.tolist()
        self._values = np.array([
            roll_speed_mpm,                                  # ST_SPD
            self.payoff.tension_n * 1e-3,                    # LTNSN
            self.takeup.tension_n * 1e-3,                    # RTNSN
            self.entry_dev_um,                               # ENTGER
            self.exit_dev_um - ecc_um,                       # EXTGER (gaugemeter)
            p.exit_gauge_mm,                                 # EXTREF
            p.entry_gauge_mm,                                # ENTREF
            self.entry_speed * 60.0,                         # ENTSPD
            roll_speed_mpm * (1 + p.forward_slip),           # EXTSPD
            (p.load_n + self.load_dev_n) / TONNE_N,          # LOAD
            self.loop.capsule_force() / TONNE_N,             # PRESS
            x + noise_um,                                    # TRUPOS
            self.ref_um,                                     # POSREF
            self.loop.current(),                             # SERVOI
            left[1] * rpm,                                   # RSLHW
            right[1] * rpm,                                  # RSRHW
            self.speed_ref,                                  # STDREF
            left[3] * 1e-3,                                  # LTREF
            right[3] * 1e-3,                                 # RTREF
            field,                                           # FIELDI
            d.torque / p.torque_per_amp,                     # ARM_I
            p.volts_per_rad_s * d.speed * field / p.field_amps,  # ARM_V
        ])
