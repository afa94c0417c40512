"""Transports by URL scheme: ``virtual[:CHANNEL]``, ``socketcan:IF``, ``udp_multicast:GROUP``, ``gpib:…``.

`_TRANSPORTS` is the registry: one line per scheme naming the module that implements it,
imported only when a URL uses it, so optional dependencies (pyserial for ``gpib``, msgpack
for ``udp_multicast``) stay optional (python-can's ``can/interfaces/`` registry is the model).
A module implements one of two things:

- a CAN transport: ``open_bus(spec) -> can.BusABC``; `open_interface` puts the face's CAN
  backend, `drivers.interface.CanInterface`, on the bus;
- a link that is not a CAN bus: ``open_interface(spec, profile, *, node, timeout_s, url)``
  returning its own backend of `drivers.face.InterfaceBase` (``gpib``).

Adding a transport is one module and one line here.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from types import ModuleType

import can

from drivers.counters import LinkCounters
from drivers.errors import BadValue
from drivers.face import InterfaceBase
from drivers.interface import CanInterface
from drivers.profile import RigProfile

_TRANSPORTS = {
    "virtual": "drivers.transports.virtual",
    "socketcan": "drivers.transports.socketcan",
    "udp_multicast": "drivers.transports.udp_multicast",
    "gpib": "drivers.gpib",
}


def schemes() -> list[str]:
    """URL schemes this build knows."""
    return sorted(_TRANSPORTS)


def split_url(url: str) -> tuple[str, str]:
    """``"udp_multicast:ff11::1"`` → ``("udp_multicast", "ff11::1")``; bad scheme → BadValue."""
    scheme, _, spec = url.partition(":")
    if scheme not in _TRANSPORTS and scheme not in can.interfaces.VALID_INTERFACES:
        raise BadValue("transport", url, f"a URL starting with one of {schemes()} or a python-can interface name")
    return scheme, spec


def _module(url: str) -> tuple[ModuleType, str]:
    scheme, spec = split_url(url)
    if scheme not in _TRANSPORTS:  # any other python-can interface, by its own name (pcan:, slcan:, …)
        return importlib.import_module("drivers.transports.python_can"), url
    return importlib.import_module(_TRANSPORTS[scheme]), spec


def open_bus(url: str) -> can.BusABC:
    """Open the python-can bus a CAN transport URL names.

    Raises:
        BadValue: an unknown scheme, or a link that is not a CAN bus (``gpib:``).
    """
    module, spec = _module(url)
    if not hasattr(module, "open_bus"):
        raise BadValue("transport", url, "a CAN transport here (gpib: URLs are opened by drivers.connect, "
                                         "or served by `bench rig serve --gpib pty|tcp:PORT`)")
    return module.open_bus(spec)


def open_interface(url: str, profile: RigProfile, *, node: int = 1, timeout_s: float = 0.5) -> InterfaceBase:
    """Open the node behind a transport URL: the link's own backend, or `CanInterface` on a CAN bus."""
    module, spec = _module(url)
    if hasattr(module, "open_interface"):
        return module.open_interface(spec, profile, node=node, timeout_s=timeout_s, url=url)
    iface = CanInterface(module.open_bus(spec), profile, node=node, timeout_s=timeout_s, url=url)
    on_bad_frame(iface.bus, functools.partial(_count_bad_frame, iface.counters))
    return iface


def on_bad_frame(bus: can.BusABC, callback: Callable[[], None]) -> None:
    """Have ``callback`` called for each datagram ``bus`` drops as no frame of the link.

    Only a bus that decodes frames itself drops any (``udp_multicast``'s `GroupBus`, which
    has an ``on_bad_frame`` attribute); on the others a bad frame reaches the receiver.
    """
    if hasattr(bus, "on_bad_frame"):
        bus.on_bad_frame = callback


def _count_bad_frame(counters: LinkCounters) -> None:
    """A frame the transport itself dropped (undecodable) is a bad frame of the link too."""
    counters.bad_frames += 1
