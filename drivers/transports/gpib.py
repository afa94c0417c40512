"""The ``gpib`` link: a Prologix-style GPIB controller on a serial port or loopback TCP socket (SPEC §3.5).

URL form (after the ``gpib:`` scheme)::

    gpib:socket://127.0.0.1:1234?addr=5        # Prologix GPIB-ETHERNET style (loopback TCP)
    gpib:/dev/pts/3?addr=5&format=binary       # Prologix GPIB-USB style (a serial device or pty)

The part before ``?`` is any pyserial URL or device path (``serial.serial_for_url``);
``addr`` is the instrument's primary GPIB address (0..30, default 5) and ``format`` is
``ascii`` (default) or ``binary`` (IEEE 488.2 definite-length blocks for scans). Other query
parameters are pyserial's and are passed through.

The controller is driven as pyvisa-py and pymeasure drive it: controller mode, no
read-after-write (``++auto 0``), nothing appended to GPIB data (``++eos 3``), EOI on the last
byte (``++eoi 1``), no EOT character, and an explicit ``++read eoi`` after each query. Host
data is ESC-escaped (CR, LF, ESC and ``+``). One `PrologixPort` serves several instruments
through per-address `GpibDevice` handles (pymeasure's ``PrologixAdapter.gpib(address)``);
``++addr`` is sent only when the addressed instrument changes (as pyvisa-py does).
"""

from __future__ import annotations

import re
import select
import threading
import time
from dataclasses import dataclass
from urllib.parse import parse_qsl, urlencode

import serial

from drivers.errors import BadValue, LinkTimeout

DEFAULT_ADDRESS = 5
ADDRESS_MAX = 30
READ_TMO_MS_RANGE = (1, 3000)
ESC, CR, LF = 0x1B, 0x0D, 0x0A
_SPECIAL = re.compile(rb"([\x1b\r\n+])")
_CONTROLLER_SETUP = b"++mode 1\n++auto 0\n++eos 3\n++eoi 1\n++eot_enable 0\n"


@dataclass(frozen=True)
class GpibUrl:
    """A parsed ``gpib:`` URL."""

    serial_url: str
    address: int
    binary: bool


def parse_url(spec: str) -> GpibUrl:
    """Split the part of a ``gpib:`` URL after the scheme; bad parts raise BadValue."""
    target, _, query = spec.partition("?")
    if not target:
        raise BadValue("gpib URL", f"gpib:{spec}",
                       "gpib:SERIAL_URL_OR_DEVICE[?addr=N], e.g. gpib:socket://127.0.0.1:1234?addr=5")
    params = dict(parse_qsl(query, keep_blank_values=True))
    address_text = params.pop("addr", str(DEFAULT_ADDRESS))
    if not address_text.isdigit() or not 0 <= int(address_text) <= ADDRESS_MAX:
        raise BadValue("gpib URL addr", address_text, f"a primary GPIB address 0..{ADDRESS_MAX}")
    fmt = params.pop("format", "ascii")
    if fmt not in ("ascii", "binary"):
        raise BadValue("gpib URL format", fmt, "'ascii' or 'binary'")
    if params:
        target = f"{target}?{urlencode(params)}"
    return GpibUrl(target, int(address_text), fmt == "binary")


def escape(data: bytes) -> bytes:
    """ESC-escape CR, LF, ESC and ``+`` so the controller passes them to the instrument as data."""
    return _SPECIAL.sub(b"\x1b\\1", data)


def response_end(buf: bytes | bytearray, start: int = 0) -> int | None:
    """Index just past the response terminator (LF outside definite-length blocks), or None.

    A response message is ``unit;unit;...`` + LF; a unit that starts with ``#<n><len>`` is an
    IEEE 488.2 definite-length block whose bytes may contain anything, LF included.

    Raises:
        BadValue: a unit starts with ``#`` but not with a well-formed block header.
    """
    if buf.find(b"#", start) < 0:  # no block: the first LF ends the message
        end = buf.find(b"\n", start)
        return None if end < 0 else end + 1
    i, n = start, len(buf)
    at_unit_start = True
    while i < n:
        b = buf[i]
        if at_unit_start and b == 0x23:  # '#'
            header = _block_header(buf, i)
            if header is None:
                return None
            i += header[0] + header[1]
            at_unit_start = False
            continue
        if b == LF:
            return i + 1
        at_unit_start = b == 0x3B  # ';'
        i += 1
    return None


def _block_header(buf: bytes | bytearray, i: int) -> tuple[int, int] | None:
    """(header bytes, payload bytes) of the definite-length block whose ``#`` is ``buf[i]``.

    Returns None while the header is still incomplete.

    Raises:
        BadValue: not ``#<n>`` followed by ``n`` (1..9) ASCII length digits.
    """
    n = len(buf)
    if i + 2 > n:
        return None
    digits = buf[i + 1] - 0x30
    if not 1 <= digits <= 9:
        raise BadValue("block header", bytes(buf[i:i + 2]), "#<1..9><length digits>")
    if i + 2 + digits > n:
        return None
    length = bytes(buf[i + 2:i + 2 + digits])
    # int() alone would take " 1", "+1" or "1_0", and a negative length would walk backwards.
    if not length.isdigit():
        raise BadValue("block header", bytes(buf[i:i + 2 + digits]), f"#{digits} then {digits} ASCII length digits")
    return 2 + digits, int(length)


def split_units(message: bytes) -> list[bytes]:
    """The units of one response message (terminator removed); blocks and quoted strings stay whole.

    Never raises: a ``#`` unit without a well-formed block header stays a text unit, which the
    caller rejects (and counts) as an unreadable answer.
    """
    body = message[:-1] if message.endswith(b"\n") else message
    units, i, n = [], 0, len(body)
    while i <= n:
        header = None
        if i < n and body[i] == 0x23:  # '#': a definite-length block
            try:
                header = _block_header(body, i)
            except BadValue:
                header = None
        end = i + header[0] + header[1] if header is not None else _unit_end(body, i)
        units.append(body[i:end])
        i = end + 1
    return units


def _unit_end(body: bytes, i: int) -> int:
    """Index of the ``;`` ending the unit that starts at ``i`` (``;`` inside "strings" does not count)."""
    quoted = False
    for j in range(i, len(body)):
        b = body[j]
        if b == 0x22:  # '"'; a doubled quote inside a string toggles twice and stays quoted
            quoted = not quoted
        elif b == 0x3B and not quoted:
            return j
    return len(body)


def block(payload: bytes) -> bytes:
    """``payload`` as an IEEE 488.2 definite-length block ``#<n><len><payload>``."""
    length = str(len(payload)).encode()
    return b"#" + str(len(length)).encode() + length + payload


def block_payload(unit: bytes) -> bytes:
    """The payload of a definite-length block unit."""
    digits = unit[1] - 0x30
    return unit[2 + digits:]


class PrologixPort:
    """One Prologix-style controller on one pyserial port, shared by several GPIB addresses.

    Args:
        port: an open pyserial port (``serial.serial_for_url(...)``); the port object owns it.
        read_tmo_ms: the controller's GPIB read timeout, ms (1..3000).
        timeout_s: how long to wait for the controller to answer its version query, s.
    """

    def __init__(self, port: serial.SerialBase, read_tmo_ms: int = 500, timeout_s: float = 0.5) -> None:
        lo, hi = READ_TMO_MS_RANGE
        if not lo <= read_tmo_ms <= hi:
            raise BadValue("++read_tmo_ms", read_tmo_ms, f"{lo}..{hi} ms")
        self.port = port
        self.port.timeout = 0  # reads return what is there; waiting is select() on the descriptor
        self.lock = threading.Lock()  # one transaction at a time: the address is the adapter's state
        self._address: int | None = None
        self._buf = bytearray()
        self._write(_CONTROLLER_SETUP + f"++read_tmo_ms {read_tmo_ms}\n".encode() + b"++ver\n")
        self.version = self._read_message(timeout_s, "the controller's ++ver answer").decode(
            errors="replace").strip()

    @classmethod
    def open(cls, serial_url: str, timeout_s: float = 0.5) -> "PrologixPort":
        """Open the controller behind a pyserial URL or device path."""
        try:
            port = serial.serial_for_url(serial_url, timeout=0, baudrate=115200)
        except (serial.SerialException, ValueError) as exc:
            raise BadValue("gpib serial port", serial_url, f"a reachable pyserial URL or device ({exc})") from exc
        try:
            return cls(port, timeout_s=timeout_s)
        except BaseException:
            port.close()
            raise

    def device(self, address: int) -> "GpibDevice":
        """A handle on the instrument at primary ``address`` (0..30) sharing this port."""
        if isinstance(address, bool) or not isinstance(address, int) or not 0 <= address <= ADDRESS_MAX:
            raise BadValue("GPIB address", address, f"a primary address 0..{ADDRESS_MAX}")
        return GpibDevice(self, address)

    def close(self) -> None:
        """Close the serial port (idempotent)."""
        self.port.close()

    def send(self, address: int, message: bytes) -> None:
        """Send one program message to the instrument at ``address``."""
        with self.lock:
            self._write(self._framed(address, message, b""))

    def ask(self, address: int, message: bytes, timeout_s: float) -> bytes:
        """Send one program message to ``address`` and return its response message (LF included).

        Raises:
            LinkTimeout: no complete response within ``timeout_s``.
        """
        with self.lock:
            # Whatever is unread belongs to an earlier, abandoned transaction (pyvisa-py does the same).
            self.port.reset_input_buffer()
            self._buf.clear()
            self._write(self._framed(address, message, b"++read eoi\n"))
            shown = message[:60].decode("ascii", "replace")
            return self._read_message(timeout_s, f"answer at GPIB address {address} to {shown!r}")

    def _framed(self, address: int, message: bytes, tail: bytes) -> bytes:
        """One write: ``++addr`` when the address changes, the escaped message, then ``tail``.

        A single write per transaction keeps Nagle's algorithm from holding back a second segment.
        """
        head = b"" if address == self._address else f"++addr {address}\n".encode()
        self._address = address
        return head + escape(message) + b"\n" + tail

    def _write(self, data: bytes) -> None:
        try:
            self.port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise LinkTimeout(f"controller accepting data ({exc})", 0.0) from exc

    def _read_message(self, timeout_s: float, waiting_for: str) -> bytes:
        fd = self.port.fileno()
        deadline = time.perf_counter() + timeout_s
        while (end := response_end(self._buf)) is None:
            remaining = deadline - time.perf_counter()
            if remaining <= 0 or not select.select([fd], [], [], remaining)[0]:
                raise LinkTimeout(waiting_for, timeout_s)
            try:
                chunk = self.port.read(65536)
            except serial.SerialException as exc:
                raise LinkTimeout(f"{waiting_for} (port failed: {exc})", 0.0) from exc
            self._buf += chunk
        message = bytes(self._buf[:end])
        del self._buf[:end]
        return message


@dataclass(frozen=True)
class GpibDevice:
    """The instrument at one primary address behind a shared `PrologixPort`."""

    port: PrologixPort
    address: int

    def write(self, message: str | bytes) -> None:
        """Send a program message (no answer expected)."""
        self.port.send(self.address, _bytes(message))

    def query(self, message: str | bytes, timeout_s: float) -> bytes:
        """Send a program message and return the response message (with its LF terminator)."""
        return self.port.ask(self.address, _bytes(message), timeout_s)


def _bytes(message: str | bytes) -> bytes:
    return message.encode("ascii") if isinstance(message, str) else message
