"""The DBC of any node id: `drivers/bench.dbc` (written for node 1) re-addressed with cantools.

Outside tools (``cantools decode``, SavvyCAN, a bus analyser) decode a node's frames with
its own DBC. Every message and signal of the template is kept as it is; only the frame IDs
move as SPEC §3.3 addresses node ``n`` (`drivers.frames.NodeIds`): an ID below 0x300 moves
up by ``n - 1``, ADC scan block ``b`` is ``0x300 | n<<4 | b``. A message the template gains
is re-addressed by the same rule, so the per-node DBC never falls behind it.
"""

from __future__ import annotations

import cantools

from drivers import frames
from drivers.frames import NodeIds


def node_frame_id(template_id: int, node: int) -> int:
    """The ID for ``node`` of the template's (node 1's) frame ``template_id``."""
    ids = NodeIds(node)
    if template_id >= NodeIds(1).adc_base:
        return ids.adc_base | (template_id & 0x7)
    return template_id + (node - 1)


def node_database(node: int) -> cantools.database.can.Database:
    """The message catalogue of ``node`` (1..15; else BadValue), a fresh copy of the template's."""
    ids = NodeIds(node)  # refuses a node id out of range before anything is loaded
    database = cantools.database.load_file(str(frames.DBC_PATH))
    for message in database.messages:
        message.frame_id = node_frame_id(message.frame_id, ids.node)
    comment = (f"hil-bench analogue interface, node id {ids.node} (generated from bench.dbc by "
               f"bench dbc --node {ids.node}): heartbeat {ids.heartbeat:#05x}, command {ids.command:#05x}, "
               f"response {ids.response:#05x}, DAC update {ids.dac:#05x}, ADC scan block b {ids.adc_base:#05x} | b.")
    # The file's own comment (CM_ "…") is its bus's; a Bus's comment has no setter.
    database.buses[:] = [cantools.database.can.Bus(bus.name, comment=comment, baudrate=bus.baudrate,
                                                   fd_baudrate=bus.fd_baudrate) for bus in database.buses]
    database.refresh()
    return database
