"""The rig as a Lawicel/slcan USB-CAN adapter (a CANable) on a pseudo-terminal.

`SlcanPtyBus` is the adapter's CAN side as a python-can bus: the node (`RigNode`) serves it
unchanged, and its frames reach the host as slcan lines on the pty; the host's ``t``/``T``
lines reach the node as received frames. So python-can's own ``slcan`` interface (or any
slcan tool) opens the printed ``/dev/pts/N`` as it would a CANable:

    bench rig serve --slcan pty          # prints slcan:/dev/pts/N
    bench run play --transport "slcan:/dev/pts/N?sleep_after_open=0"

Host commands (each ends with CR; the answer is CR for OK, BEL for an error), as the Lawicel
CAN232 / CANUSB manual and the CANable slcan firmware define them:

- ``O`` open, ``L`` open listen-only, ``C`` close (frames flow only while open);
- ``S0``..``S8`` bitrate 10 k..1 Mbit/s and ``sXXYY`` BTR0/BTR1, only while closed;
- ``V`` → ``VHHSS`` hardware/software version, ``N`` → ``NXXXX`` serial number,
  ``F`` → ``FXX`` status flags (bit 3: data overrun, the host not reading), ``Z0``/``Z1`` time stamps (kept off);
- ``tIIILDD…`` / ``TIIIIIIIILDD…`` / ``rIIIL`` / ``RIIIIIIIIL`` transmit (answer ``z``/``Z`` + CR).

An empty command (python-can sends one as its "no data bitrate" code) answers CR. The node's
frames are written as ``tIIILDD…`` CR (``T…`` for extended IDs). A host that stops reading
fills the pty: frames that do not fit are dropped and counted (``overruns``), as a real
adapter's transmit queue overflows, so a vanished host never stalls the node.
"""

from __future__ import annotations

import errno
import os
import selectors
import termios
import time
import tty

import can

BITRATES = {"S0": 10_000, "S1": 20_000, "S2": 50_000, "S3": 100_000, "S4": 125_000, "S5": 250_000,
            "S6": 500_000, "S7": 800_000, "S8": 1_000_000}
VERSION = "V1013"  # hardware 10, software 13: what a CANable's slcan firmware reports
SERIAL_NUMBER = "NB001"
_OK, _ERROR = b"\r", b"\a"


class SlcanPtyBus(can.BusABC):
    """A Lawicel/slcan adapter on a new pseudo-terminal, seen from its CAN side.

    Attributes:
        path: the pty device a host opens (``/dev/pts/N``).
        bitrate: the bitrate the host chose with ``S``n, bit/s (None until it does).
        is_open: the host opened the channel (``O`` or ``L``) and has not closed it.
        listen_only: opened with ``L``: the host's transmit commands answer BEL.
        overruns: node frames dropped because the host did not read them.
    """

    def __init__(self, **kwargs: object) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo and no CR/LF translation before a host configures the line
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.bitrate: int | None = None
        self.is_open = False
        self.listen_only = False
        self.overruns = 0
        self._line = bytearray()
        self._received: list[can.Message] = []
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._master, selectors.EVENT_READ)
        self.channel_info = f"slcan adapter on {self.path}"
        super().__init__(channel=self.path, **kwargs)

    # --- the CAN side (the node) ------------------------------------------------------------
    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Pass a node frame to the host (dropped while the channel is closed, as on a real bus)."""
        if not self.is_open or msg.is_error_frame:
            return
        self._write(_frame_line(msg))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._received:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._selector.select(remaining):
                return None, False
            self._read_host()
            if deadline is not None and time.monotonic() >= deadline:
                break
        return (self._received.pop(0) if self._received else None), False

    def shutdown(self) -> None:
        """Close the pty (once: the node's serve loop and its caller may both shut it down)."""
        if self._is_shutdown:
            return
        super().shutdown()
        self._selector.close()
        os.close(self._master)
        os.close(self._slave)

    # --- the host side (the pty) ------------------------------------------------------------
    def _read_host(self) -> None:
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno == errno.EIO:  # no host has the slave open: nothing to read
                return
            raise
        *lines, rest = (bytes(self._line) + data).replace(b"\n", b"\r").split(b"\r")
        self._line = bytearray(rest)
        answer = b"".join(self.command(line.decode("ascii", errors="replace")) for line in lines)
        if answer:
            self._write(answer)

    def command(self, line: str) -> bytes:
        """Carry out one host command (without its CR); returns the answer bytes."""
        head = line[:1]
        if head in ("t", "T", "r", "R"):
            msg = _parse_frame(line)
            if msg is None or not self.is_open or self.listen_only:
                return _ERROR
            self._received.append(msg)
            return b"z\r" if head.islower() else b"Z\r"
        if head in ("O", "L") and line[1:] == "":
            if self.is_open:
                return _ERROR
            # What the pty held from before (a previous host's unread frames) is not this host's.
            termios.tcflush(self._slave, termios.TCIFLUSH)
            self.is_open, self.listen_only = True, head == "L"
            return _OK
        if line == "C":
            self.is_open = self.listen_only = False
            return _OK
        if line in BITRATES or (head == "s" and len(line) == 5 and _is_hex(line[1:])):
            if self.is_open:
                return _ERROR
            self.bitrate = BITRATES.get(line)
            return _OK
        if line == "V":
            return VERSION.encode() + _OK
        if line == "N":
            return SERIAL_NUMBER.encode() + _OK
        if line == "F":
            flags = 0x08 if self.overruns else 0
            return f"F{flags:02X}".encode() + _OK
        if line in ("Z0", "Z1", ""):
            return _OK
        return _ERROR

    def _write(self, data: bytes) -> None:
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            if exc.errno != errno.EIO:  # EIO: no host has the slave open
                raise
            written = 0
        if written < len(data):
            self.overruns += 1


def _is_hex(text: str) -> bool:
    return all(c in "0123456789abcdefABCDEF" for c in text)


def _frame_line(msg: can.Message) -> bytes:
    kind = ("R" if msg.is_extended_id else "r") if msg.is_remote_frame else ("T" if msg.is_extended_id else "t")
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
    return f"{kind}{ident}{msg.dlc:d}{data}\r".encode()


def _parse_frame(line: str) -> can.Message | None:
    """A host transmit command (``t123201FF``) as a frame; None when malformed."""
    extended, remote = line[0] in "TR", line[0] in "rR"
    id_len = 8 if extended else 3
    ident, dlc_text, data = line[1:1 + id_len], line[1 + id_len:2 + id_len], line[2 + id_len:]
    if len(ident) != id_len or not _is_hex(ident) or not dlc_text.isdigit() or int(dlc_text) > 8:
        return None
    frame_id, dlc = int(ident, 16), int(dlc_text)
    if frame_id > (0x1FFFFFFF if extended else 0x7FF):
        return None
    if remote:
        return None if data else can.Message(arbitration_id=frame_id, is_extended_id=extended,
                                             is_remote_frame=True, dlc=dlc, timestamp=time.time())
    if len(data) != 2 * dlc or not _is_hex(data):
        return None
    return can.Message(arbitration_id=frame_id, is_extended_id=extended, data=bytes.fromhex(data),
                       timestamp=time.time())
