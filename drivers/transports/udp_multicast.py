"""CAN frames as python-can UDP multicast datagrams on an interface-local IPv6 group (``ff11:…``).

The wire format (msgpack), receiving and timestamps are python-can's (`UdpMulticastBus`,
`GeneralPurposeUdpMulticastBus`); the sockets are ours, because python-can's bind every
interface and hear any group and unicast on the port:

- IPv6 only, hop limit 0, on one interface (`multicast_interface`: loopback where it carries
  multicast, else the one the kernel's ``ff00::/8`` route names, as on hosts whose ``lo`` has
  no MULTICAST flag). The kernel loops a multicast datagram back to the members on this host
  before it looks at the hop limit; with hop limit 0 (and, on a non-loopback interface, with
  the interface-local scope of ``ff11::``) it then discards it: nothing is ever sent onto a
  network, and nothing from one is accepted.
- The receiving socket is bound to the group address itself, never a wildcard: only
  datagrams sent to this group reach it. Unicast to ``[::1]:PORT`` or ``[::]:PORT`` and
  other ``ff11::`` groups on the same port never arrive (the kernel has no socket for them).
- Frames go out of a second socket, connected to the group: it sends
  only, accepts nothing (a connected UDP socket takes datagrams from its peer only, and no
  datagram comes from a multicast address), and is not listening (``ss -lunp`` does not list it).
- A socket filter drops this bus's own frames in the kernel (the kernel loops every
  datagram back to every member on the host, the sender included).
- The link carries classic CAN data frames with 11-bit IDs (SPEC §3.3) and error frames.
  Any other datagram that arrives (one that does not unpack, a CAN FD, remote or 29-bit
  frame) is a bad frame: counted in `GroupBus.bad_frames`, reported to ``on_bad_frame``
  and dropped. No datagram raises out of `recv`.

``udp_multicast:`` without a group uses a default group of the user's own
(`default_group`): two users' benches on one host never reach each other's rigs by default.
"""

from __future__ import annotations

import ctypes
import ipaddress
import os
import socket
import struct
from collections.abc import Callable
from pathlib import Path

import can
from can.interfaces.udp_multicast.bus import SO_TIMESTAMPNS, GeneralPurposeUdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from drivers.errors import BadValue

DEFAULT_PORT = 43113
HOP_LIMIT = 0
"""Interface-local: looped back to the members on this host, never sent out of it."""
_GROUP_PREFIX = 0xFF11_6869_6C62 << 80  # ff11:6869:6c62::/48, "hilb" in ASCII after the scope


def default_group(uid: int | None = None) -> str:
    """The group ``udp_multicast:`` means for user ``uid`` (default: this process's), ``ff11:6869:6c62::UID``.

    The uid fills the low 32 bits, so every user of the host has a group of their own.
    """
    return str(ipaddress.IPv6Address(_GROUP_PREFIX | (os.getuid() if uid is None else uid) & 0xFFFF_FFFF))


def open_bus(spec: str) -> GroupBus:
    """``udp_multicast:[GROUP][@PORT]`` with GROUP an ``ff11::/16`` address (default `default_group`)."""
    group, _, port = spec.partition("@")
    group = group or default_group()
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
    return GroupBus(str(addr), port_no)


_SO_ATTACH_FILTER = 26  # <linux/filter.h>; not in the socket module


_IFF_MULTICAST = 0x1000  # <linux/if.h>


def multicast_interface() -> int:
    """Index of the interface the link's multicast uses: ``lo`` if it carries multicast, else the kernel's choice.

    The kernel's choice is the device of its ``ff00::/8`` route (``/proc/net/ipv6_route``).

    Raises:
        can.CanInitializationError: no interface carries IPv6 multicast on this host.
    """
    if int(Path("/sys/class/net/lo/flags").read_text(), 16) & _IFF_MULTICAST:
        return socket.if_nametoindex("lo")
    for line in Path("/proc/net/ipv6_route").read_text().splitlines():
        dest, prefix_len, *_, device = line.split()
        if dest.startswith("ff") and prefix_len == "08":
            return socket.if_nametoindex(device)
    raise can.CanInitializationError("no interface carries IPv6 multicast here (no ff00::/8 route)")


class _GroupSocket(GeneralPurposeUdpMulticastBus):
    """python-can's multicast receiver with its socket bound to the group, on `multicast_interface` only."""

    def _create_socket(self, address_family: socket.AddressFamily) -> socket.socket:
        if address_family != socket.AF_INET6:
            raise OSError("IPv6 only")
        interface = multicast_interface()
        sock = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            # Bench and rig of one host bind the same group and port; each gets every datagram.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            self.timestamp_nanosecond = True
            sock.bind((self.group, self.port, 0, interface))
            sock.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_JOIN_GROUP,
                            socket.inet_pton(socket.AF_INET6, self.group) + struct.pack("@I", interface))
            return sock
        except OSError:
            sock.close()
            raise


class GroupBus(can.BusABC):
    """A CAN bus on one interface-local IPv6 multicast group and port (see the module docstring).

    Args:
        group: an ``ff11::/16`` address.
        port: the UDP port, 1024..65535.

    Attributes:
        group, port: where it is bound.
        bad_frames: datagrams dropped as not a classic CAN frame of this link.
        on_bad_frame: called once for each of them (the interface's or node's own counter).
    """

    def __init__(self, group: str, port: int) -> None:
        super().__init__(channel=group)
        self.group, self.port = group, port
        self.channel_info = f"udp_multicast {group} port {port}"
        self.bad_frames = 0
        self.on_bad_frame: Callable[[], None] | None = None
        self._rx = _GroupSocket(group, port, HOP_LIMIT)
        interface = multicast_interface()
        self._tx = socket.socket(socket.AF_INET6, socket.SOCK_DGRAM)
        try:
            self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, HOP_LIMIT)
            self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_IF, interface)
            self._tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_LOOP, 1)
            self._tx.connect((group, port, 0, interface))
            self._filter_own_frames(self._tx.getsockname()[1])
        except OSError:
            self._tx.close()
            self._rx.shutdown()
            raise

    def _filter_own_frames(self, own_port: int) -> None:
        # At a UDP socket's filter the packet starts at the UDP header: source port first.
        program = [(0x28, 0, 0, 0),              # ldh [0]: the source port
                   (0x15, 0, 1, own_port),       # jeq own_port ? next : skip one
                   (0x06, 0, 0, 0),              # ret 0: drop
                   (0x06, 0, 0, 0xFFFFFFFF)]     # ret all: keep the whole datagram
        code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *op) for op in program))
        self._rx._socket.setsockopt(socket.SOL_SOCKET, _SO_ATTACH_FILTER,
                                    struct.pack("HL", len(program), ctypes.addressof(code)))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        received = self._rx.recv(timeout)
        if received is None:
            return None, False
        data, _, timestamp = received
        try:
            msg = unpack_message(data, replace={"timestamp": timestamp}, check=True)
        except Exception:  # msgpack raises a dozen kinds; whatever it is, the datagram is no frame
            msg = None
        if msg is None or not (msg.is_error_frame or _classic_data_frame(msg)):
            self.bad_frames += 1
            if self.on_bad_frame is not None:
                self.on_bad_frame()
            return None, False
        return msg, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to the group (``timeout``: s a full send buffer may block, None: no limit)."""
        if timeout != self._tx.gettimeout():
            self._tx.settimeout(timeout)
        try:
            self._tx.send(pack_message(msg))
        except TimeoutError:
            raise can.CanTimeoutError(f"send buffer still full after {timeout} s") from None
        except OSError as exc:
            raise can.CanOperationError(f"failed to send via socket: {exc}") from exc

    def fileno(self) -> int:
        """The receiving socket's descriptor (for select)."""
        return self._rx.fileno()

    def shutdown(self) -> None:
        """Close both sockets (idempotent)."""
        super().shutdown()
        self._tx.close()
        self._rx.shutdown()


def _classic_data_frame(msg: can.Message) -> bool:
    return (not msg.is_fd and not msg.is_extended_id and not msg.is_remote_frame
            and 0 <= msg.arbitration_id <= 0x7FF and len(msg.data) <= 8)
