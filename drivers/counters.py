"""Link counters: everything the driver detected, so tests compare injected with detected."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass
class LinkCounters:
    """Counts kept by one connected interface (frames and faults)."""

    frames_tx: int = 0
    frames_rx: int = 0
    scans: int = 0
    lost: int = 0
    duplicate: int = 0
    out_of_order: int = 0
    mux_slips: int = 0
    resyncs: int = 0
    resent: int = 0
    timeouts: int = 0
    bad_frames: int = 0
    error_frames: int = 0
    late_scans: int = 0
    """Scans whose frames came after a newer scan (each late frame is also in ``out_of_order``)."""
    ratiometric: int = 0
    """Scans whose REF slot read off nominal but within tolerance, corrected ratiometrically."""
    late_commands: int = 0
    """Realtime commands sent after the node had taken their tick (its scan was on the bus first)."""

    def as_dict(self) -> dict[str, int]:
        """A plain copy, for logs and JSON."""
        return asdict(self)
