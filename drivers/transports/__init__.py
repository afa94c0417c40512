"""Transports by URL scheme: ``virtual[:CHANNEL]``, ``socketcan:IF``, ``udp_multicast:GROUP``.

Each transport is one small module whose ``open_bus(spec)`` returns a python-can bus; the
modules are imported lazily so optional dependencies stay optional (python-can's
``can/interfaces/`` registry is the model). The scheme is the key of ``drivers.connect()``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Protocol

import can

from drivers.errors import BadValue

_TRANSPORTS = {
    "virtual": "drivers.transports.virtual",
    "socketcan": "drivers.transports.socketcan",
    "udp_multicast": "drivers.transports.udp_multicast",
    "gpib": "drivers.transports.gpib",  # an IEEE-488 link, not a CAN bus: drivers.connect opens it
}


class Transport(Protocol):
    """A transport module: turns the part of the URL after the scheme into a bus."""

    def open_bus(self, spec: str) -> can.BusABC: ...


def schemes() -> list[str]:
    """URL schemes this build knows."""
    return sorted(_TRANSPORTS)


def split_url(url: str) -> tuple[str, str]:
    """``"udp_multicast:ff11::1"`` → ``("udp_multicast", "ff11::1")``; bad scheme → BadValue."""
    scheme, _, spec = url.partition(":")
    if scheme not in _TRANSPORTS:
        raise BadValue("transport", url, f"a URL starting with one of {schemes()}")
    return scheme, spec


def open_bus(url: str) -> can.BusABC:
    """Open the python-can bus a transport URL names."""
    scheme, spec = split_url(url)
    module: Transport = importlib.import_module(_TRANSPORTS[scheme])  # type: ignore[assignment]
    return module.open_bus(spec)


def on_bad_frame(bus: can.BusABC, callback: Callable[[], None]) -> None:
    """Have ``callback`` called for each datagram ``bus`` drops as no frame of the link.

    Only a bus that decodes frames itself drops any (``udp_multicast``'s `GroupBus`, which
    has an ``on_bad_frame`` attribute); on the others a bad frame reaches the receiver.
    """
    if hasattr(bus, "on_bad_frame"):
        bus.on_bad_frame = callback
