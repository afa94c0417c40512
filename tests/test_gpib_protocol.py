"""Scripted protocol tests of the GPIB face: exact bytes sent → bytes answered (pymeasure-style).

Driver side: `GpibInterface` talks to a scripted port that fails on any unexpected write and on
any scripted pair left unused. Server side: the Prologix-compatible controller and the SCPI
rig are fed host bytes and must answer exactly the scripted bytes.
"""

from __future__ import annotations

import os
from contextlib import contextmanager

import numpy as np
import pytest

from drivers.errors import BadValue, FrameLost, LinkTimeout, MuxSlip, RigFault
from drivers.gpib import GpibInterface
from drivers.transports.gpib import PrologixPort, escape, parse_url, response_end, split_units
from virtual_rig.gpib_server import PrologixAdapter
from drivers.profiles import load_profile
from virtual_rig.scpi_rig import ScpiRig

DEMO = load_profile("demo")
SETUP = b"++mode 1\n++auto 0\n++eos 3\n++eoi 1\n++eot_enable 0\n++read_tmo_ms 500\n++ver\n"
VERSION = b"Prologix GPIB-USB Version 6.107\n"
OK = b'0,"No error"\n'


class ScriptedPort:
    """A pyserial stand-in: each write must be the next scripted ``sent``; its ``answer`` becomes readable.

    The answer goes through a real pipe, so the driver's ``select()`` waits on it as on a port.
    An answer of ``None`` means the instrument stays silent.
    """

    def __init__(self, pairs: list[tuple[bytes, bytes | None]]) -> None:
        self.pairs = list(pairs)
        self.timeout = None
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)

    def write(self, data: bytes) -> int:
        assert self.pairs, f"unscripted write {data!r}"
        sent, answer = self.pairs.pop(0)
        assert data == sent, f"sent {data!r}, script expected {sent!r}"
        if answer:
            os.write(self._w, answer)
        return len(data)

    def fileno(self) -> int:
        return self._r

    def read(self, size: int) -> bytes:
        try:
            return os.read(self._r, size)
        except BlockingIOError:
            return b""

    def reset_input_buffer(self) -> None:
        self.read(1 << 16)

    def close(self) -> None:
        os.close(self._r)
        os.close(self._w)


@contextmanager
def scripted(pairs, binary=False, timeout_s=0.5):
    """A `GpibInterface` at address 5 on a scripted port; fails if any pair goes unused."""
    fmt = b"INT" if binary else b"ASC"
    port = ScriptedPort([(SETUP, VERSION), (b"++addr 5\nSYST:ERR?\n++read eoi\n", OK), (b"*CLS\n", None),
                         (b"*CLS;FORM:DATA " + fmt + b";:SYST:ERR?\n++read eoi\n", OK), *pairs])
    link = PrologixPort(port)
    iface = GpibInterface(link.device(5), DEMO, timeout_s=timeout_s, binary=binary)
    try:
        yield iface
    finally:
        port.close()
    assert not port.pairs, f"scripted pairs never used: {port.pairs}"


def _running(iface, tick=0):
    iface._use_slots([31, 0, 1])
    iface._tick = tick


def test_opening_configures_the_controller_like_pyvisa_py_and_reads_its_version():
    with scripted([]) as iface:
        assert iface.device.port.version == VERSION.decode().strip()


def test_every_query_is_followed_by_read_eoi_and_a_write_is_not():
    with scripted([(b"*CLS;SYST:NODE?;:SYST:ERR?\n++read eoi\n", b"1,1,2,4382624;" + OK),
                   (b"*CLS;SYST:SAFE;:SYST:ERR?\n++read eoi\n", OK)]) as iface:
        assert iface.identify().profile_crc == 4382624
        iface.system.safe()


def test_host_data_is_escaped_cr_lf_esc_and_plus():
    assert escape(b"A+B\rC\nD\x1bE") == b"A\x1b+B\x1b\rC\x1b\nD\x1b\x1bE"
    with scripted([(b"*CLS;SYST:WATC \x1b+5;:SYST:ERR?\n++read eoi\n", OK)]) as iface:
        iface.command("SYST:WATC +5")
    with scripted([(b"*CLS\x1b\r\n", None)]) as iface:
        iface.device.write("*CLS\r")


def test_exchange_is_one_message_and_one_answer_per_tick():
    sent = b"DAC:CODE 2100,2048,2048,2048;:CLOCK:STEP;:ADC:SCAN?\n++read eoi\n"
    with scripted([(sent, b"1,3900,2100,2050\n")]) as iface:
        _running(iface)
        scan = iface.exchange([2100, 2048])
    assert scan.tick == 1 and scan.raw == (3900, 2100, 2050) and scan.codes.tolist() == [2100, 2050]
    assert iface.counters.frames_tx == 3 and iface.counters.scans == 1


def test_stream_packs_a_window_of_ticks_into_one_message():
    step = ";:CLOCK:STEP;:ADC:SCAN?"
    sent = f"DAC:CODE 2000,2048,2048,2048{step};:DAC:CODE 2001,2048,2048,2048{step}\n++read eoi\n".encode()
    with scripted([(sent, b"4,3900,2000,2048;5,3900,2001,2048\n")]) as iface:
        _running(iface, tick=3)
        result = iface.stream([[2000, 2048], [2001, 2048]], window=2)
    assert [s.tick for s in result.scans] == [4, 5] and result.faults == [] and iface.tick == 5


def test_a_binary_scan_block_may_contain_lf_bytes():
    payload = np.array([10, 3900, 10, 2058], dtype="<u4").tobytes()  # tick 10 and a code 10: LF bytes
    assert b"\n" in payload
    answer = b"#216" + payload + b"\n"
    assert response_end(answer) == len(answer) and response_end(answer[:-1]) is None
    with scripted([(b"DAC:CODE 2048,2048,2048,2048;:CLOCK:STEP;:ADC:SCAN?\n++read eoi\n", answer)],
                  binary=True) as iface:
        _running(iface, tick=9)
        scan = iface.exchange([2048])
    assert scan.tick == 10 and scan.raw == (3900, 10, 2058)


def test_an_instrument_error_is_a_typed_error_and_the_queue_is_cleared_before_each_command():
    with scripted([(b"*CLS;DAC:CODE?;:SYST:ERR?\n++read eoi\n", b'-240,"Hardware error;node 1 lost"\n'),
                   (b"*CLS;SYST:WATC 7;:SYST:ERR?\n++read eoi\n", b'-222,"Data out of range;watchdog"\n')]) as iface:
        with pytest.raises(RigFault, match="node 1 lost") as fault:
            iface.dac.read()
        assert fault.value.code == -240
        with pytest.raises(BadValue, match="Data out of range"):
            iface.system.watchdog(7)


def test_bad_values_are_refused_before_anything_is_sent():
    with scripted([]) as iface:
        _running(iface)
        with pytest.raises(BadValue, match="0..4095"):
            iface.exchange([5000])
        with pytest.raises(BadValue, match="sample interval"):
            iface.clock.configure(5.0)
        with pytest.raises(BadValue, match="mux channel"):
            iface.mux.configure([40])


def test_a_mux_slip_is_counted_and_the_scan_list_resent():
    with scripted([(b"DAC:CODE 2048,2048,2048,2048;:CLOCK:STEP;:ADC:SCAN?\n++read eoi\n", b"1,2048,2050,3900\n"),
                   (b"*CLS;MUX:SCAN 0,1;:SYST:ERR?\n++read eoi\n", OK)]) as iface:
        _running(iface)
        with pytest.raises(MuxSlip):
            iface.exchange([2048])
    assert iface.counters.mux_slips == 1 and iface.counters.resyncs == 1


def test_a_lost_scan_reads_the_reason_from_the_error_queue():
    with scripted([(b"DAC:CODE 2048,2048,2048,2048;:CLOCK:STEP;:ADC:SCAN?\n++read eoi\n", b"0,3900,2048,2048\n"),
                   (b"SYST:ERR?\n++read eoi\n", b'-230,"Data corrupt or stale;frame lost: expected tick 1"\n'),
                   (b"SYST:ERR?\n++read eoi\n", OK)]) as iface:
        _running(iface)
        with pytest.raises(FrameLost, match="Data corrupt or stale") as lost:
            iface.exchange([2048])
    assert lost.value.expected_tick == 1 and lost.value.got_tick == 0 and iface.counters.lost == 1
    assert iface.tick == 1  # the sequence moves on, as on CAN


def test_a_silent_instrument_is_a_link_timeout_never_a_hang():
    with scripted([(b"*CLS;SYST:NODE?;:SYST:ERR?\n++read eoi\n", None)], timeout_s=0.05) as iface:
        with pytest.raises(LinkTimeout, match="GPIB address 5"):
            iface.identify()
    assert iface.counters.timeouts == 1


def test_url_parsing_and_its_errors():
    url = parse_url("socket://127.0.0.1:1234?addr=7&format=binary&logging=debug")
    assert (url.serial_url, url.address, url.binary) == ("socket://127.0.0.1:1234?logging=debug", 7, True)
    assert parse_url("/dev/pts/3").address == 5
    for bad in ("socket://x:1?addr=31", "socket://x:1?addr=a", "socket://x:1?format=hex", "?addr=5"):
        with pytest.raises(BadValue):
            parse_url(bad)
    assert split_units(b'1,2;#13abc;0,"No error"\n') == [b"1,2", b"#13abc", b'0,"No error"']


# --- the server side: host bytes in, controller/instrument bytes out ---------------------------------

@pytest.fixture
def controller():
    rig = ScpiRig(DEMO, seed=0)
    yield PrologixAdapter({5: rig})
    rig.close()


def play(adapter, pairs):
    """Feed each ``sent`` and compare with its ``answered``; every pair is played."""
    for sent, answered in pairs:
        got = adapter.feed(sent)
        assert got == answered, f"sent {sent!r}: answered {got!r}, script expected {answered!r}"


def test_server_escaped_plus_is_data_and_escaped_cr_lf_do_not_end_the_line(controller):
    play(controller, [(b"\x1b+\x1b+ver\n++read eoi\n", b""),  # data "++ver" to the instrument: no such header
                      (b"SYST:ERR?\n++read eoi\n", b'-113,"Undefined header;++ver"\n'),  # then -420: nothing to read
                      (b"*IDN\x1b\n?\n", b""), (b"++read eoi\n", b""),  # the LF was data: "*IDN\n?" is no header
                      (b"SYST:ERR?;:SYST:ERR?;:SYST:ERR?\n++read eoi\n",
                       b'-420,"Query UNTERMINATED";-113,"Undefined header;*IDN\\x0a?";-420,"Query UNTERMINATED"\n')])


def test_server_read_eoi_read_until_a_char_and_the_eot_character(controller):
    play(controller, [(b"MUX:SCAN 0,1;:MUX:SCAN?\n", b""), (b"++read 44\n", b"31,"), (b"++read eoi\n", b"0,1\n"),
                      (b"++eot_enable 1\n++eot_char 42\nCLOCK:MODE?\n++read eoi\n", b"LOCKSTEP\n*"),
                      (b"++eot_enable\n++eot_char\n", b"1\n42\n")])


def test_server_auto_reads_after_every_write_and_a_command_without_answer_queues_420(controller):
    play(controller, [(b"++auto 1\n*OPC?\n", b"1\n"), (b"*CLS\n", b""),
                      (b"++auto 0\nSYST:ERR?\n++read eoi\n", b'-420,"Query UNTERMINATED"\n')])


def test_server_error_queue_for_bad_commands_and_out_of_range_values(controller):
    play(controller, [
        (b"FOO:BAR 1;DAC:CODE 5000;DAC:CODE;CLOCK:INT 5;CLOCK:MODE FAST;MUX:SCAN 40;CLOCK:STEP;DAC:CODE x\n", b""),
        (b"SYST:ERR?;SYST:ERR?;SYST:ERR?;SYST:ERR?\n++read eoi\n",
         b'-113,"Undefined header;FOO:BAR";'
         b'-222,"Data out of range;DAC:CODE codes[0]: got 5000, expected an integer code 0..4095";'
         b'-109,"Missing parameter;DAC:CODE <c0>[,<c1>[,<c2>[,<c3>]]]";'
         b'-222,"Data out of range;CLOCK:INTerval 5 s, expected 0.0001..1"\n'),
        (b"SYSTEM:ERROR:NEXT?;:syst:err?;SYST:ERR?;*STB?\n++read eoi\n",
         b'-224,"Illegal parameter value;CLOCK:MODE FAST, expected LOCKstep or REALtime";'
         b'-222,"Data out of range;MUX:SCAN input 0 is 40, expected 0..31";'
         b'-221,"Settings conflict;the clock is stopped (CLOCK:STARt first)";20\n'),
        (b"SYST:ERR?\n++read eoi\n", b'-104,"Data type error;DAC:CODE code 0 \'x\' is not a number"\n'),
        (b"SYST:ERR?\n++read eoi\n", b'0,"No error"\n')])


def test_server_query_interrupted_queue_overflow_and_clear(controller):
    play(controller, [(b"*OPC?\n*OPC?\n++read eoi\n", b"1\n"),
                      (b"SYST:ERR?\n++read eoi\n", b'-410,"Query INTERRUPTED"\n'),
                      (b"FOO;" * 20 + b"\n", b""), (b"*STB?\n++read eoi\n", b"20\n")])
    errors = []
    for _ in range(17):
        errors.append(controller.feed(b"SYST:ERR?\n++read eoi\n").split(b",")[0])
    assert errors == [b"-113"] * 15 + [b"-350", b"0"]
    play(controller, [(b"FOO\n*CLS;:SYST:ERR?\n++read eoi\n", b'0,"No error"\n')])


def test_server_clock_steps_latch_the_dac_codes_and_report_ticks(controller):
    play(controller, [(b"MUX:SCAN 0,1;:CLOCK:STAR;:CLOCK:TICK?\n++read eoi\n", b"0\n"),
                      (b"DAC:CODE 3000,2048;:CLOCK:STEP;:CLOCK:STEP;:CLOCK:TICK?;:DAC:CODE?\n++read eoi\n",
                       b"2\n;3000,2048,2048,2048\n".replace(b"\n;", b";")),
                      (b"++trg\nCLOCK:TICK?\n++read eoi\n", b"3\n"),
                      (b"CLOCK:INT 0.002\nSYST:ERR?\n++read eoi\n", b'-221,"Settings conflict;the clock is running '
                                                                     b'(CLOCK:STOP first)"\n'),
                      (b"CLOCK:STOP;:CLOCK:INT 0.002;:CLOCK:INT?;:SYST:STAT?\n++read eoi\n",
                       b"0.002000;IDLE,3,0,0,0\n")])


def test_server_terminators_eos_and_eoi(controller):
    # No EOI and no appended terminator: the instrument has not seen the end of the message yet.
    play(controller, [(b"++eoi 0\n++eos 3\n*OPC?\n++read eoi\n", b""),
                      (b"++eos 2\n;*OPC?\n++read eoi\n", b"1;1\n"),
                      (b"++eos\n++eoi\n", b"2\n0\n")])


def test_server_controller_commands_queries_and_bad_arguments(controller):
    play(controller, [(b"++addr\n++addr 9 96\n++addr\n", b"5\n9 96\n"),
                      (b"*IDN?\n++read eoi\n++spoll\n", b""),  # nobody at address 9: silence, as on a real bus
                      (b"++addr 5\n++spoll\n++srq\n++mode\n", b"0\n0\n1\n"),
                      (b"++read_tmo_ms 50\n++read_tmo_ms\n", b"50\n"),
                      (b"++read_tmo_ms 5000\n",
                       b"Invalid argument to ++read_tmo_ms: '5000', expected one number 1..3000\n"),
                      (b"++addr 31\n", b"Invalid argument to ++addr: '31', expected one number 0..30\n"),
                      (b"++bogus\n", b"Unrecognized command\n"),
                      (b"*OPC?\n++clr\n++read eoi\n", b""),  # device clear dropped the unread answer
                      (b"++rst\n++read_tmo_ms\n", b"500\n")])
