"""Classic CAN timing: worst-case frame lengths and the bus-load figures the console and `bench perf` state."""

from __future__ import annotations

import pytest

from bench.perf import bus_load, can_fit, frame_bits, url_bitrate
from drivers.errors import BadValue
from tui.rig_panel import _load_text


def test_worst_case_frame_lengths_are_the_published_ones():
    # Davis et al. 2007: 8 data bytes are 135 bits with an 11-bit ID, 160 with a 29-bit one.
    assert frame_bits(8) == 135 and frame_bits(8, extended=True) == 160
    assert frame_bits(0) == 55 and frame_bits(1) == 65
    with pytest.raises(BadValue):
        frame_bits(9)


def test_load_is_stated_for_the_urls_bitrate_else_1_mbit():
    assert url_bitrate("virtual") == url_bitrate("socketcan:can0") == 1_000_000
    assert url_bitrate("pcan:PCAN_USBBUS1?bitrate=500000&fd=false") == 500_000
    assert bus_load(1000, 500_000) == pytest.approx(0.27)
    assert _load_text(7400, "virtual") == "would be 100% of a 1 Mbit/s CAN bus"
    assert _load_text(1000, "slcan:/dev/pts/3?bitrate=500000") == "≈ 27% of a 500 kbit/s CAN bus"


def test_a_rate_fits_a_bus_until_its_worst_case_traffic_fills_it():
    fits = can_fit(2000, 2.0)  # a DAC frame and one scan block a tick
    assert fits["1000000"] == {"load_pct": 54.0, "fits": True}
    assert fits["500000"] == {"load_pct": 108.0, "fits": False}


def test_perf_reports_each_rates_traffic_against_500_k_and_1_m_and_the_stated_bitrate():
    from bench.cli.perf import format_table
    from bench.perf import run_all

    figures = run_all(ticks=50, realtime_s=0.1, rates=(1000.0,), repeats=1, bitrate=250_000)
    rate = figures["realtime"]["1000"]
    assert 2.0 <= rate["frames_per_tick"] < 2.2  # a DAC frame and the demo's one scan block, heartbeats aside
    assert set(rate["can_bus"]) == {"250000", "500000", "1000000"}
    assert rate["can_bus"]["250000"]["load_pct"] == pytest.approx(4 * rate["can_bus"]["1000000"]["load_pct"], abs=0.2)
    assert figures["bitrate"] == 250_000 and figures["stream_can_load_pct"] > 0
    table = format_table(figures)
    assert "of a 250 kbit/s bus" in table and "worst-case 135-bit frames" in table
