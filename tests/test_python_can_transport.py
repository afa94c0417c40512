"""``--transport INTERFACE:CHANNEL?KEY=VALUE&…``: any python-can interface by its own name."""

from __future__ import annotations

import pytest

from bench.cli import main
from drivers.errors import BadValue
from drivers.transports.python_can import parse_spec


def test_options_become_typed_keyword_arguments():
    assert parse_spec("/dev/ttyACM0?bitrate=1000000&tty_baudrate=115200&fd=false&sleep_after_open=0.5") == (
        "/dev/ttyACM0", {"bitrate": 1000000, "tty_baudrate": 115200, "fd": False, "sleep_after_open": 0.5})
    assert parse_spec("can0?host=192.168.0.10&port=29536") == ("can0", {"host": "192.168.0.10", "port": 29536})
    assert parse_spec("?index=0") == (None, {"index": 0})
    assert parse_spec("PCAN_USBBUS1") == ("PCAN_USBBUS1", {})


@pytest.mark.parametrize("spec", ["x?bitrate", "x?bit-rate=1", "x?bitrate=1&bitrate=2"])
def test_malformed_options_are_bad_values(spec):
    with pytest.raises(BadValue):
        parse_spec(spec)


@pytest.mark.parametrize("argv", [["run", "play", "--cycles", "1"], ["rig", "serve"]])
def test_a_known_interface_without_its_driver_is_a_one_line_rig_error(argv, capsys):
    # The PEAK PCAN-Basic library is not installed on these machines (nor on CI).
    assert main([*argv, "--transport", "pcan:PCAN_USBBUS1?bitrate=1000000"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'pcan'" in err and "pcanbasic library not found" in err, err


def test_an_unknown_interface_name_is_bad_input(capsys):
    assert main(["run", "play", "--transport", "pcn:PCAN_USBBUS1"]) == 2
    assert "python-can interface name" in capsys.readouterr().err
