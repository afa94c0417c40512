"""CAN frame catalogue of the analogue interface (SPEC §3.3).

`drivers/bench.dbc` is the single source of truth, written for node id 1. For node ``n``
every ID below 0x300 moves up by ``n - 1`` and ADC scan block ``b`` is ``0x300 | n<<4 | b``.
Cold frames (commands, responses, heartbeats) are coded with cantools from the DBC; the hot
frames (DAC update, ADC scan block) use the hand-written codec below, which a property test
proves bit-identical to cantools.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import cantools

from drivers.errors import BadValue

DBC_PATH = Path(__file__).with_name("bench.dbc")
SLOTS_PER_BLOCK = 4
MAX_BLOCKS = 8
TICK_MODULUS = 1 << 16
PROTOCOL_VERSION = 1


class Opcode(enum.IntEnum):
    """Command opcodes (DBC value table of ``Command.Opcode``)."""

    IDENTIFY = 1
    RESET = 2
    CLOCK_CFG = 3
    CLOCK_START = 4
    CLOCK_STOP = 5
    MUX_CFG = 6
    DAC_SAFE = 7
    WATCHDOG = 8
    STATUS = 9
    DAC_READ = 10
    RELEASE = 11


CONFIGURING = frozenset({Opcode.RESET, Opcode.CLOCK_CFG, Opcode.CLOCK_START, Opcode.CLOCK_STOP, Opcode.MUX_CFG,
                         Opcode.DAC_SAFE, Opcode.WATCHDOG, Opcode.RELEASE})
"""Commands only the node's owner may send (node ownership, drivers/README.md); the rest only read."""
REFUSED = 0
"""``RespOpcode`` of the answer to a configuring command from a bench that does not own the node."""
NO_SESSION = 0
"""The ``Session`` of a sender that claims nothing (a third-party tool)."""
OWNER_LEASE_S = 3.0
"""An owner heard from neither by command nor by DAC frame for this long is taken as lost, s."""


class Status(enum.IntEnum):
    """Response status codes."""

    OK = 0
    BAD_OPCODE = 1
    BAD_ARGUMENT = 2
    WRONG_STATE = 3
    FAULT = 4
    IN_USE = 5


class NodeState(enum.IntEnum):
    """Node states carried by heartbeats and STATUS."""

    IDLE = 0
    RUNNING = 1
    FAULT = 2


class FaultFlag(enum.IntFlag):
    """Bits of a heartbeat's ``FaultFlags``."""

    WATCHDOG = 0x1  # the node is in FAULT, its DACs at their safe codes
    MUX_SLIPPED = 0x2  # the multiplexer is out of step with its slot list
    REF_DRIFT = 0x4  # the ADC reference has drifted from its calibration
    PLANT = 0x8  # a simulated rig's plant could not compute its next state (it diverged)


class ClockMode(enum.IntEnum):
    """Clock modes of SPEC §3.4."""

    LOCKSTEP = 0
    REALTIME = 1


@dataclass(frozen=True)
class NodeIds:
    """The arbitration IDs one node uses."""

    node: int

    def __post_init__(self) -> None:
        if not 1 <= self.node <= 15:
            raise BadValue("node id", self.node, "1..15")

    @property
    def heartbeat(self) -> int:
        return 0x080 + self.node

    @property
    def command(self) -> int:
        return 0x100 + self.node

    @property
    def response(self) -> int:
        return 0x180 + self.node

    @property
    def dac(self) -> int:
        return 0x200 + self.node

    @property
    def adc_base(self) -> int:
        """ID of scan block 0; block b is ``adc_base | b`` (so ``id & 0x7F8 == adc_base``)."""
        return 0x300 | self.node << 4


@cache
def database() -> cantools.database.can.Database:
    """The DBC message catalogue."""
    return cantools.database.load_file(str(DBC_PATH))


def _node1_id(frame_id: int, node: int) -> int:
    """The DBC (node 1) ID of a frame of ``node``."""
    if frame_id >= 0x300:
        return 0x310 | (frame_id & 0x7)
    return frame_id - (node - 1)


def encode(name: str, signals: dict[str, Any], node: int) -> tuple[int, bytes]:
    """Encode a cold frame by DBC message name; returns (arbitration id, data)."""
    msg = database().get_message_by_name(name)
    data = msg.encode(signals, strict=True)
    return msg.frame_id + (node - 1), bytes(data)


def decode(frame_id: int, data: bytes, node: int) -> tuple[str, dict[str, Any]]:
    """Decode a cold frame of ``node`` into (message name, signals as plain ints)."""
    try:
        msg = database().get_message_by_frame_id(_node1_id(frame_id, node))
        return msg.name, msg.decode(bytes(data), decode_choices=False)
    except (KeyError, cantools.database.errors.DecodeError) as exc:
        raise BadValue(f"frame {frame_id:#05x}", bytes(data).hex(), f"a frame of the DBC catalogue ({exc})") from None


# --- hot codec: tick u16 + four 12-bit codes, little-endian, 64 bits --------------------------

def pack_codes(tick: int, codes: tuple[int, int, int, int] | list[int]) -> bytes:
    """Pack a tick and four 12-bit codes (DAC update or ADC scan block)."""
    c0, c1, c2, c3 = codes
    word = (tick & 0xFFFF) | (c0 & 0xFFF) << 16 | (c1 & 0xFFF) << 28 | (c2 & 0xFFF) << 40 | (c3 & 0xFFF) << 52
    return word.to_bytes(8, "little")


def unpack_codes(data: bytes) -> tuple[int, tuple[int, int, int, int]]:
    """Unpack (tick, four codes) from an 8-byte hot frame.

    Raises:
        BadValue: the payload is not 8 bytes long.
    """
    if len(data) != 8:
        raise BadValue("hot frame length", len(data), "8 bytes")
    word = int.from_bytes(data, "little")
    return word & 0xFFFF, (word >> 16 & 0xFFF, word >> 28 & 0xFFF, word >> 40 & 0xFFF, word >> 52 & 0xFFF)


def unwrap_tick(low16: int, near: int) -> int:
    """The full tick whose low 16 bits are ``low16``, closest to ``near``."""
    delta = (low16 - near) % TICK_MODULUS
    if delta >= TICK_MODULUS // 2:
        delta -= TICK_MODULUS
    return near + delta
