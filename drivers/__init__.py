"""The analogue-interface abstraction (SPEC §3) and its transports.

    >>> import drivers
    >>> iface = drivers.connect("virtual:bench", profile)     # a node must serve that channel
    >>> iface.mux.configure(["y0", "y1"]); iface.clock.configure(0.01, "lockstep")
    >>> iface.clock.start(); scan = iface.exchange([2100, 2048])

`drivers` knows nothing of the simulated rig: a virtual node sits on the other side of the
bus exactly as hardware would.
"""

from __future__ import annotations

from drivers.errors import BadValue, BenchError, FrameLost, LinkTimeout, MuxSlip, NodeInUse, ProfileError, RigFault
from drivers.face import InterfaceBase, StreamResult
from drivers.interface import CanInterface
from drivers.profile import RigProfile
from drivers.scan import Scan
from drivers.transports import open_bus, open_interface, schemes

__all__ = ["connect", "InterfaceBase", "CanInterface", "Scan", "StreamResult", "RigProfile", "BenchError",
           "BadValue", "ProfileError", "LinkTimeout", "FrameLost", "MuxSlip", "RigFault", "NodeInUse", "open_bus",
           "schemes"]


def connect(url: str, profile: RigProfile, node: int = 1, timeout_s: float = 0.5) -> InterfaceBase:
    """Open the node behind a transport URL (``virtual[:CH]``, ``socketcan:IF``, ``udp_multicast:GROUP``,
    ``gpib:SERIAL_URL[?addr=N]``); the scheme picks the link (`drivers.transports`).

    Every link offers the same face (`drivers.face.InterfaceBase`). On ``gpib:`` the GPIB
    address in the URL chooses the instrument and ``node`` is not used.

    Args:
        url: the transport URL.
        profile: the rig profile the node serves (what its channels mean).
        node: node id 1..15 (CAN transports).
        timeout_s: how long a silent link is tolerated, s.
    """
    return open_interface(url, profile, node=node, timeout_s=timeout_s)
