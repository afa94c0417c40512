"""Linux kernel SocketCAN (``socketcan:vcan0``, ``socketcan:can0``): cross-process, real hardware.

``socketcan:IF[?node=N&KEY=VALUE…]``: with ``node=N`` the kernel's CAN_RAW filter passes only
node N's frames (`node_filters`) to this socket, so frames of other nodes sharing the bus (or a
flood of foreign traffic) never reach the process; on the ``virtual`` and ``udp_multicast``
transports every frame arrives and `drivers.interface.CanInterface` drops the foreign ones in
Python. Any other pair is a keyword argument of python-can's socketcan bus (e.g.
``receive_own_messages=true``). The bitrate of a real interface is the kernel's, set with
``ip link set can0 type can bitrate 1000000`` before the bench opens it.
"""

from __future__ import annotations

import socket
from pathlib import Path

import can

from drivers.errors import BadValue
from drivers.frames import NodeIds
from drivers.transports.python_can import parse_spec

_STANDARD = 0x7FF


def kernel_has_can() -> bool:
    """True where the kernel offers AF_CAN raw sockets (a vcan/can interface may still be missing)."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError:
        return False
    return True


def interface_up(name: str) -> bool:
    """True where the kernel has AF_CAN and a network interface ``name`` (e.g. ``vcan0``) that is up."""
    flags = Path("/sys/class/net") / name / "flags"
    try:
        return kernel_has_can() and int(flags.read_text(), 16) & 0x1 == 0x1  # IFF_UP
    except (OSError, ValueError):
        return False


def node_filters(node: int) -> list[dict[str, int | bool]]:
    """python-can ``can_filters`` passing exactly node ``node``'s frames (SPEC §3.3), both directions.

    Heartbeat, command, response and DAC IDs match whole; the ADC scan blocks
    ``0x300 | n<<4 | b`` (b = 0..7) match under the mask 0x7F8. Extended-ID frames never match.
    """
    ids = NodeIds(node)
    whole = [{"can_id": i, "can_mask": _STANDARD, "extended": False}
             for i in (ids.heartbeat, ids.command, ids.response, ids.dac)]
    return whole + [{"can_id": ids.adc_base, "can_mask": 0x7F8, "extended": False}]


def open_bus(spec: str) -> can.BusABC:
    """``socketcan:IF[?node=N&KEY=VALUE…]``: the named kernel interface, optionally filtered to node N."""
    channel, kwargs = parse_spec(spec)
    if not channel:
        raise BadValue("socketcan transport", spec, "an interface name, e.g. socketcan:vcan0")
    node = kwargs.pop("node", None)
    if node is not None:
        if isinstance(node, bool) or not isinstance(node, int) or not 1 <= node <= 15:
            raise BadValue("socketcan node filter", node, "a node id 1..15, e.g. socketcan:vcan0?node=2")
        kwargs["can_filters"] = node_filters(node)
    try:
        return can.Bus(interface="socketcan", channel=channel, **kwargs)
    except (OSError, can.CanError) as exc:
        raise BadValue("socketcan transport", spec, f"an existing CAN interface ({exc})") from exc
