"""The analogue-interface abstraction (SPEC §3) and its transports.

    >>> import drivers
    >>> iface = drivers.connect("virtual:bench", profile)     # a node must serve that channel
    >>> iface.mux.configure(["y0", "y1"]); iface.clock.configure(0.01, "lockstep")
    >>> iface.clock.start(); scan = iface.exchange([2100, 2048])

`drivers` knows nothing of the simulated rig: a virtual node sits on the other side of the
bus exactly as hardware would.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

from drivers.counters import LinkCounters
from drivers.errors import BadValue, BenchError, FrameLost, LinkTimeout, MuxSlip, ProfileError, RigFault
from drivers.interface import CanInterface, StreamResult
from drivers.profile import RigProfile
from drivers.scan import Scan
from drivers.transports import on_bad_frame, open_bus, schemes

if TYPE_CHECKING:
    from drivers.gpib import GpibInterface

__all__ = ["connect", "CanInterface", "Scan", "StreamResult", "RigProfile", "BenchError", "BadValue",
           "ProfileError", "LinkTimeout", "FrameLost", "MuxSlip", "RigFault", "open_bus", "schemes"]


def connect(url: str, profile: RigProfile, node: int = 1, timeout_s: float = 0.5) -> "CanInterface | GpibInterface":
    """Open the node behind a transport URL (``virtual[:CH]``, ``socketcan:IF``, ``udp_multicast:GROUP``,
    ``gpib:SERIAL_URL[?addr=N]``).

    A ``gpib:`` URL (``gpib:socket://127.0.0.1:1234?addr=5`` or ``gpib:/dev/pts/3?addr=5``, see
    `drivers.transports.gpib`) returns a `drivers.gpib.GpibInterface` with the same face; there the
    GPIB address chooses the instrument and ``node`` is not used.

    Args:
        url: the transport URL.
        profile: the rig profile the node serves (what its channels mean).
        node: node id 1..15 (CAN transports).
        timeout_s: how long a silent link is tolerated, s.
    """
    scheme, _, spec = url.partition(":")
    if scheme == "gpib":
        from drivers import gpib  # imported here: only GPIB users need the serial stack

        return gpib.connect(spec, profile, timeout_s=timeout_s)
    iface = CanInterface(open_bus(url), profile, node=node, timeout_s=timeout_s, url=url)
    on_bad_frame(iface.bus, functools.partial(_count_bad_frame, iface.counters))
    return iface


def _count_bad_frame(counters: LinkCounters) -> None:
    """A frame the transport itself dropped (undecodable) is a bad frame of the link too."""
    counters.bad_frames += 1
