"""The hot-frame codec is bit-identical to cantools on the DBC; decoders never crash."""

from __future__ import annotations

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import frames
from drivers.interface import CanInterface
from virtual_rig.node import RigNode
from virtual_rig.plants import make_plant
from drivers.profiles import load_profile

codes12 = st.integers(0, 4095)
ticks = st.integers(0, 0xFFFF)
# No per-example deadline: the first example parses the DBC, which on a loaded 2-core machine
# took longer than hypothesis's default 200 ms (a flaky DeadlineExceeded, not a slow codec).
no_deadline = settings(deadline=None)


@no_deadline
@given(tick=ticks, c=st.tuples(codes12, codes12, codes12, codes12))
def test_dac_frame_matches_cantools(tick, c):
    msg = frames.database().get_message_by_name("DacUpdate")
    ours = frames.pack_codes(tick, c)
    theirs = msg.encode({"Tick": tick, "Code0": c[0], "Code1": c[1], "Code2": c[2], "Code3": c[3]})
    assert ours == bytes(theirs)
    assert frames.unpack_codes(bytes(theirs)) == (tick, c)


@no_deadline
@given(block=st.integers(0, 7), tick=ticks, c=st.tuples(codes12, codes12, codes12, codes12),
       node=st.integers(1, 15))
def test_adc_block_matches_cantools(block, tick, c, node):
    ids = frames.NodeIds(node)
    frame_id = ids.adc_base | block
    assert frame_id & 0x7F8 == ids.adc_base and frame_id & 0x7 == block
    name, signals = frames.decode(frame_id, frames.pack_codes(tick, c), node)
    assert name == f"AdcScan{block}"
    assert signals == {"Tick": tick, **{f"Slot{4 * block + i}": c[i] for i in range(4)}}


@pytest.fixture(scope="module")
def parts():
    profile = load_profile("demo")
    bench = CanInterface(can.Bus(interface="virtual", channel="fuzz-codec"), profile)
    node = RigNode(can.Bus(interface="virtual", channel="fuzz-codec-node"), profile, make_plant(profile, 0))
    yield bench, node
    bench.close()
    node.bus.shutdown()


frames_st = st.builds(
    lambda fid, data, err: can.Message(arbitration_id=fid, data=data, is_extended_id=False, is_error_frame=err),
    st.sampled_from([0x081, 0x101, 0x181, 0x201, 0x310, 0x311, 0x317, 0x7FF]) | st.integers(0, 0x7FF),
    st.binary(min_size=0, max_size=8), st.booleans())
OURS = {0x081, 0x181, *range(0x310, 0x318)}


@settings(max_examples=300, deadline=None)
@given(msgs=st.lists(frames_st, max_size=20))
def test_malformed_frames_are_counted_never_raised(parts, msgs):
    bench, node = parts
    for msg in msgs:
        before = bench.counters.as_dict()
        bench._dispatch(msg)   # the bench's decoder: never raises
        node._on_frame(msg)    # the node's decoder: never raises
        after = bench.counters.as_dict()
        if msg.is_error_frame:
            assert after["error_frames"] == before["error_frames"] + 1
        elif msg.arbitration_id in OURS:
            assert after["frames_rx"] == before["frames_rx"] + 1
            if msg.arbitration_id >= 0x310 and len(msg.data) != 8:
                assert after["bad_frames"] == before["bad_frames"] + 1
        else:
            assert after == before, "a frame of another node or the bench's own changed the counters"


def test_short_hot_frame_is_a_counted_drop(parts):
    bench, _ = parts
    before = bench.counters.bad_frames
    bench._dispatch(can.Message(arbitration_id=0x310, data=b"\x01\x02", is_extended_id=False))
    assert bench.counters.bad_frames == before + 1
