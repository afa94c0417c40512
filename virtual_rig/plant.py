"""The `Plant` capability: what a simulated rig's physics must offer the DAQ node.

The node owns the bus, the clock, the ADC (reference, rounding to codes, clamping at
0..4095, MUX channels 30 = GND and 31 = REF) and node-level faults. A plant owns the
physics between the DAC outputs and the analogue inputs, including its own sensor noise.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Protocol

import numpy as np


class Plant(Protocol):
    """Codes in, analogue inputs out, advanced in fixed sub-steps inside each interval."""

    def reset(self) -> None:
        """Return to the initial state (same seed, same noise sequence)."""

    def step(self, dac_codes: np.ndarray, interval_s: float) -> np.ndarray:
        """Hold ``dac_codes`` (int, shape (4,)) for ``interval_s`` seconds, then sample.

        Returns:
            float array of shape (32,): each MUX input at the end of the interval, in ADC
            code units, unrounded and unclamped (the node's ADC quantises and clamps).
            Entries for MUX 30/31 are ignored (the node wires GND and REF there).
        """

    def inject_fault(self, name: str, params: Mapping[str, Any]) -> None:
        """Arm a plant-level fault (e.g. ``"spike"``, ``"valve-stick"``).

        Raises:
            drivers.errors.BadValue: unknown fault name or parameter.
        """

    def fault_counts(self) -> dict[str, int]:
        """How many times each plant-level fault has fired so far."""

