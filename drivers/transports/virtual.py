"""In-process python-can ``virtual`` bus: the embedded default (SPEC §3.5).

The bus is python-can's own `VirtualBus` (same channel registry, so stock ``virtual`` buses on
the same channel hear it and are heard), with two costs of its hot path taken out:

- `VirtualBus.send` gives every receiver a ``copy.deepcopy`` of the frame, about 4.5 µs of
  Python a copy; `CopyingVirtualBus.send` builds the same copy directly (0.9 µs), with its
  own ``bytearray`` of the payload, so sender and receivers still share no mutable object.
- An unbounded receive queue is a C ``queue.SimpleQueue`` instead of the pure-Python
  ``queue.Queue`` (a put and a get cost 0.1 µs instead of 1.35 µs).

On the embedded transport the bench, the rig's node and the log writer share one interpreter,
so these microseconds are a real part of a pipelined tick (measured in docs/performance.md).
"""

from __future__ import annotations

import queue
import time

import can
from can.interfaces import virtual

DEFAULT_CHANNEL = "bench"


class CopyingVirtualBus(virtual.VirtualBus):
    """python-can's `VirtualBus`, copying each frame for each receiver without ``deepcopy``.

    It uses `VirtualBus`'s own ``channel`` (the channel's list of receive queues) and ``queue``
    attributes, as `VirtualBus.send` does; ``tests/test_core_link.py`` checks the frames it
    delivers against the installed python-can's.

    Args:
        channel: any hashable channel identifier; buses on the same one hear each other.
        receive_own_messages: also deliver sent frames to this bus's own queue.
        rx_queue_size: receive queue capacity in frames (0: unbounded, a ``SimpleQueue``).
        kwargs: passed on to `VirtualBus`.
    """

    def __init__(self, channel: can.typechecking.Channel = "channel-0", receive_own_messages: bool = False,
                 rx_queue_size: int = 0, **kwargs: object) -> None:
        super().__init__(channel=channel, receive_own_messages=receive_own_messages, rx_queue_size=rx_queue_size,
                         **kwargs)
        if rx_queue_size == 0:
            fast: queue.SimpleQueue[can.Message] = queue.SimpleQueue()
            # Same put/get signature and Empty exception as queue.Queue, so stock VirtualBus
            # senders on this channel feed it unchanged. A frame put in the replaced queue was
            # sent before this constructor returned: like one sent before it began, unheard.
            with virtual.channels_lock:
                self.channel[self.channel.index(self.queue)] = fast
                self.queue = fast  # type: ignore[assignment]

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Put a copy of ``msg`` on every other bus of the channel (as `VirtualBus.send` does).

        Raises:
            can.CanOperationError: the bus is shut down, or a bounded receive queue stayed full
                for ``timeout`` seconds.
        """
        self._check_if_open()
        timestamp = msg.timestamp if self.preserve_timestamps else time.time()
        all_sent = True
        for bus_queue in self.channel:
            if bus_queue is self.queue and not self.receive_own_messages:
                continue
            copy = can.Message(timestamp=timestamp, arbitration_id=msg.arbitration_id,
                               is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                               is_error_frame=msg.is_error_frame, channel=self.channel_id, dlc=msg.dlc,
                               data=bytearray(msg.data), is_fd=msg.is_fd, is_rx=bus_queue is not self.queue,
                               bitrate_switch=msg.bitrate_switch, error_state_indicator=msg.error_state_indicator)
            try:
                bus_queue.put(copy, block=True, timeout=timeout)
            except queue.Full:
                all_sent = False
        if not all_sent:
            raise can.CanOperationError("Could not send message to one or more recipients")


def open_bus(spec: str) -> can.BusABC:
    """``virtual`` or ``virtual:CHANNEL``: every bus on the same channel name hears the others."""
    return CopyingVirtualBus(channel=spec or DEFAULT_CHANNEL, receive_own_messages=False)
