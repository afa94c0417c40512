"""python-can's UDP multicast bus on an interface-local IPv6 group (``ff11:…``).

Interface-local scope never leaves the host, so cross-process tests need no kernel modules
and send nothing onto a network. Other groups are refused: a bench must never spray frames
onto a site network by accident.
"""

from __future__ import annotations

import ctypes
import ipaddress
import socket
import struct

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message

from drivers.errors import BadValue

DEFAULT_GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"  # python-can's own IPv6 default, scope ff11
DEFAULT_PORT = 43113


def open_bus(spec: str) -> can.BusABC:
    """``udp_multicast:GROUP[@PORT]`` with GROUP an ``ff11::/16`` address (default python-can's)."""
    group, _, port = (spec or DEFAULT_GROUP).partition("@")
    try:
        addr = ipaddress.IPv6Address(group)
    except ValueError:
        raise BadValue("udp_multicast group", group, "an IPv6 address in ff11::/16") from None
    if addr not in ipaddress.IPv6Network("ff11::/16"):
        raise BadValue("udp_multicast group", group, "an interface-local IPv6 group in ff11::/16")
    try:
        port_no = int(port) if port else DEFAULT_PORT
    except ValueError:
        raise BadValue("udp_multicast port", port, "an integer 1024..65535") from None
    if not 1024 <= port_no <= 65535:
        raise BadValue("udp_multicast port", port_no, "an integer 1024..65535")
    return OwnFramesDroppedBus(channel=str(addr), port=port_no, hop_limit=1)


_SO_ATTACH_FILTER = 26  # <linux/filter.h>; not in the socket module


class OwnFramesDroppedBus(UdpMulticastBus):
    """python-can's UDP multicast bus that does not hear its own frames.

    The kernel loops every datagram sent to the group back to every member on the host, the
    sender's own socket included, and python-can's bus sends from the socket it receives on:
    each bus received, unpacked and built a `can.Message` of every frame it sent, only for
    the interface to ignore it. On a rig in another process that was one useless receive per
    frame on each side. Here frames go out of a second socket with a port of its own, and a
    socket filter (classic BPF) on the receiving socket drops datagrams from that port in the
    kernel: nothing wakes the process for its own frames. Receiving is python-can's.
    """

    def __init__(self, channel: str, port: int, hop_limit: int) -> None:
        super().__init__(channel=channel, port=port, hop_limit=hop_limit, receive_own_messages=False)
        self._tx = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hop_limit)
            self._tx.bind(("::", 0))
            own_port = self._tx.getsockname()[1]
            # At a UDP socket's filter the packet starts at the UDP header: source port first.
            program = [(0x28, 0, 0, 0),              # ldh [0]: the source port
                       (0x15, 0, 1, own_port),       # jeq own_port ? next : skip one
                       (0x06, 0, 0, 0),              # ret 0: drop
                       (0x06, 0, 0, 0xFFFFFFFF)]     # ret all: keep the whole datagram
            code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *op) for op in program))
            # A filter belongs to the socket, not the descriptor: set it through a duplicate of
            # the receiving socket's public `fileno()`, then close the duplicate.
            with socket.fromfd(self.fileno(), socket.AF_INET6, socket.SOCK_DGRAM) as receiving:
                receiving.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER,
                                     struct.pack("HL", len(program), ctypes.addressof(code)))
        except OSError:
            self._tx.close()
            super().shutdown()
            raise
        self._destination = (channel, port)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to the group (``timeout``: s a full send buffer may block, None: no limit)."""
        if timeout != self._tx.gettimeout():
            self._tx.settimeout(timeout)
        try:
            self._tx.sendto(pack_message(msg), self._destination)
        except TimeoutError:
            raise can.CanTimeoutError(f"send buffer still full after {timeout} s") from None
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc

    def shutdown(self) -> None:
        self._tx.close()
        super().shutdown()
