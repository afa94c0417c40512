"""Any python-can interface by its own name: ``INTERFACE:CHANNEL[?KEY=VALUE&…]`` (SPEC §14).

    pcan:PCAN_USBBUS1?bitrate=1000000
    kvaser:0?bitrate=500000
    slcan:/dev/ttyACM0?bitrate=1000000&tty_baudrate=115200
    gs_usb:?index=0&bitrate=1000000
    socketcand:can0?host=192.168.0.10&port=29536

``INTERFACE`` is a name in ``can.interfaces.VALID_INTERFACES``; ``CHANNEL`` is passed to
``can.Bus`` as is (a string; empty: none); each query pair becomes a keyword argument of
``can.Bus``, its value read as an int, then a float, then ``true``/``false``, else kept as text
(``%XX`` escapes decoded). The bench's own schemes (``virtual``, ``socketcan``,
``udp_multicast``, ``gpib``) keep their own modules; this one serves every other name.

A known interface that cannot be opened (no driver library, no device, a refused connection)
raises `AdapterUnavailable`, a rig/link failure (the CLI's exit 3), in one line. python-can
warns through its ``can`` logger while an interface probes for its driver; those records are
held back while the bus opens and dropped when it fails, so the error stays one line.
"""

from __future__ import annotations

import logging
from urllib.parse import parse_qsl

import can

from drivers.errors import BadValue, BenchError


class AdapterUnavailable(BenchError):
    """A python-can interface the URL names could not be opened (driver, device or server missing)."""


def interfaces() -> list[str]:
    """The interface names python-can knows (the ``INTERFACE`` part of a URL)."""
    return sorted(can.interfaces.VALID_INTERFACES)


def parse_spec(spec: str) -> tuple[str | None, dict[str, object]]:
    """``"/dev/ttyACM0?bitrate=1000000&fd=false"`` → ``("/dev/ttyACM0", {"bitrate": 1000000, "fd": False})``."""
    channel, _, query = spec.partition("?")
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError as exc:
        raise BadValue("transport options", query, "KEY=VALUE pairs joined by '&'") from exc
    kwargs: dict[str, object] = {}
    for key, text in pairs:
        if not key.isidentifier():
            raise BadValue("transport option name", key, "a python-can keyword argument, e.g. bitrate")
        if key in kwargs:
            raise BadValue("transport option", key, "each option once")
        kwargs[key] = _value(text)
    return channel or None, kwargs


def _value(text: str) -> object:
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def open_bus(url: str) -> can.BusABC:
    """Open ``INTERFACE:CHANNEL[?KEY=VALUE&…]`` with python-can's own interface of that name.

    Raises:
        BadValue: not a python-can interface name, or malformed options.
        AdapterUnavailable: the interface is known but could not be opened.
    """
    interface, _, spec = url.partition(":")
    if interface not in can.interfaces.VALID_INTERFACES:
        raise BadValue("transport", url, f"a python-can interface name, one of {interfaces()}")
    channel, kwargs = parse_spec(spec)
    held = _HeldRecords()
    logger = logging.getLogger("can")
    logger.addHandler(held)
    propagate, logger.propagate = logger.propagate, False
    try:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # interfaces raise anything: OSError, NameError, CanError, TimeoutError…
        detail = " ".join(str(exc).split()) or type(exc).__name__
        raise AdapterUnavailable(f"python-can interface {interface!r} channel {channel!r} could not be opened "
                                 f"(driver, device or server missing?): {detail}") from exc
    finally:
        logger.removeHandler(held)
        logger.propagate = propagate
    for record in held.records:  # it opened: what it warned about still matters
        logger.handle(record)
    return bus


class _HeldRecords(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)
