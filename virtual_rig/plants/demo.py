"""A small linear plant for tests: channel 0 first order, channel 1 second order.

Each output follows its DAC code (same 12-bit units, unity DC gain about mid-scale) with
seeded Gaussian sensor noise. The plant is linear and its input is held over the interval,
so one exact ZOH transition per interval is the sub-stepped solution to rounding error:
stable at any interval and cheap enough to leave the bus as the bottleneck.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.linalg import expm

from drivers.errors import BadValue
from drivers.profile import MUX_CHANNELS, RigProfile

_DEFAULTS = {"tau_s": 0.05, "wn_hz": 5.0, "zeta": 0.5, "noise_codes": 0.0}
RANGES = {"tau_s": 100.0, "wn_hz": 1000.0, "zeta": 100.0, "noise_codes": 100.0}
"""The largest value of each key: beyond it the plant is a typo, not a test rig."""
_NOISE_BLOCK = 4096  # noise drawn in blocks: one generator call per 2048 ticks, same sequence


class DemoPlant:
    """Two linear channels: y0 ← u0 through 1/(τs+1), y1 ← u1 through ωn²/(s²+2ζωn s+ωn²).

    Profile ``[plant]`` keys: ``tau_s`` (s), ``wn_hz`` (Hz), ``zeta``, ``noise_codes`` (codes,
    standard deviation).
    """

    def __init__(self, profile: RigProfile, rng: np.random.Generator) -> None:
        params = dict(_DEFAULTS)
        for key, value in profile.plant_params.items():
            if key not in _DEFAULTS:
                raise BadValue(f"{profile.source}: plant.{key}", "unknown key", f"one of {sorted(_DEFAULTS)}")
            # `value < 0` is False for NaN: finiteness is checked first, or NaN would reach the physics.
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise BadValue(f"{profile.source}: plant.{key}", value, "a finite non-negative number")
            if value > RANGES[key]:
                raise BadValue(f"{profile.source}: plant.{key}", value, f"at most {RANGES[key]:g}")
            params[key] = value
        if params["tau_s"] <= 0 or params["wn_hz"] <= 0:
            raise BadValue(f"{profile.source}: plant", params, "tau_s > 0 and wn_hz > 0")
        self._params = params
        self._seed_state = rng.bit_generator.state
        self._rng = rng
        wn = 2 * np.pi * params["wn_hz"]
        # States: [y0, y1, dy1]; inputs: [u0, u1], all as deviations from mid-scale.
        self._a = np.array([[-1 / params["tau_s"], 0, 0], [0, 0, 1], [0, -wn * wn, -2 * params["zeta"] * wn]])
        self._b = np.array([[1 / params["tau_s"], 0], [0, 0], [0, wn * wn]])
        self._cache: dict[float, tuple[list[list[float]], list[list[float]]]] = {}
        self._out = np.full(MUX_CHANNELS, 2048.0)
        self.reset()

    def reset(self) -> None:
        """Back to rest at mid-scale with the noise sequence restarted."""
        self._x = [0.0, 0.0, 0.0]
        self._rng.bit_generator.state = self._seed_state
        self._noise: list[float] = []
        self._noise_at = 0

    def _transition(self, h: float) -> tuple[list[list[float]], list[list[float]]]:
        """Exact ZOH (Ad, Bd) for an interval of ``h`` seconds, as plain floats (3 states are
        cheaper in Python arithmetic than in numpy calls)."""
        if h not in self._cache:
            n = self._a.shape[0]
            m = np.zeros((n + 2, n + 2))
            m[:n, :n], m[:n, n:] = self._a * h, self._b * h
            e = expm(m)
            self._cache[h] = (e[:n, :n].tolist(), e[:n, n:].tolist())
        return self._cache[h]

    def step(self, dac_codes: np.ndarray, interval_s: float) -> np.ndarray:
        """Advance one sample interval exactly; return the MUX inputs (codes)."""
        ad, bd = self._transition(interval_s)
        u0, u1 = float(dac_codes[0]) - 2048.0, float(dac_codes[1]) - 2048.0
        x0, x1, x2 = self._x
        self._x = [ad[0][0] * x0 + bd[0][0] * u0,
                   ad[1][1] * x1 + ad[1][2] * x2 + bd[1][1] * u1,
                   ad[2][1] * x1 + ad[2][2] * x2 + bd[2][1] * u1]
        out = self._out.copy()
        out[0], out[1] = 2048.0 + self._x[0], 2048.0 + self._x[1]
        if self._params["noise_codes"]:
            if self._noise_at + 2 > len(self._noise):
                self._noise = self._rng.normal(0.0, self._params["noise_codes"], _NOISE_BLOCK).tolist()
                self._noise_at = 0
            out[0] += self._noise[self._noise_at]
            out[1] += self._noise[self._noise_at + 1]
            self._noise_at += 2
        return out

    def inject_fault(self, name: str, params: Mapping[str, Any]) -> None:
        """The demo plant has no plant-level faults; node-level ones still apply."""
        raise BadValue("fault", name, "a node-level fault (the demo plant has none of its own)")

    def fault_counts(self) -> dict[str, int]:
        """No plant-level faults."""
        return {}
