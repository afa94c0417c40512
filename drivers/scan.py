"""What one tick of the ADC delivers to the bench."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True, slots=True)
class Scan:
    """One converted scan.

    Attributes:
        tick: tick number since the clock started.
        t: tick time, s (``tick × interval``).
        raw: codes as read, one per scan slot; slot 0 is REF.
        codes: per configured channel (slots 1..), ratiometrically corrected by REF, codes.
        values: ``codes`` in engineering units per the rig profile.
        received: ``time.perf_counter()`` when the last frame of the scan arrived, s.
        stamp: the bus's timestamp of that frame (python-can's, on the ``time.time()`` clock:
            the sender's on a virtual bus, the kernel's receipt over UDP), s; 0 when unknown.
    """

    tick: int
    t: float
    raw: tuple[int, ...]
    codes: np.ndarray
    values: np.ndarray
    received: float = field(default=0.0, compare=False)
    stamp: float = field(default=0.0, compare=False)

    @property
    def ref(self) -> int:
        """The REF reading of slot 0, codes."""
        return self.raw[0]
