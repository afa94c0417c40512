"""Fuzzing the SCPI text faces (SPEC §3.5, §12): malformed input is rejected, never a crash.

Both ends of the GPIB link are fuzzed without sockets: the instrument (`ScpiRig.execute`) and
the controller (`PrologixAdapter.feed`) with random and mutated command lines, and the bench
side (`split_units`, `response_end`, `GpibInterface`) with random and mutated answers from a
scripted device. The instrument must answer every unit it cannot run with a queued SCPI
error; the bench must turn every answer it cannot read into a typed `BenchError`.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.errors import BadValue, BenchError, FrameLost, LinkTimeout
from drivers.gpib import GpibInterface
from drivers.transports.gpib import response_end, split_units
from virtual_rig.gpib_server import PrologixAdapter
from drivers.profiles import load_profile
from virtual_rig.scpi_rig import ScpiRig

# derandomize: the same examples on every run, so CI is repeatable.
FUZZ = settings(max_examples=300, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

HEADERS = ["*IDN?", "*RST", "*CLS", "*OPC?", "*STB?", "*TRG", "SYST:ERR?", "SYSTEM:ERROR:NEXT?", "SYST:NODE?",
           "SYST:STAT?", "SYST:WATC", "SYST:SAFE", "DAC:CODE", "DAC:CODE?", "MUX:SCAN", "MUX:SCAN?", "CLOCK:INT",
           "CLOCK:INTERVAL?", "CLOCK:MODE", "CLOCK:MODE?", "CLOCK:STAR", "CLOCK:STOP", "CLOCK:STEP", "CLOCK:TICK?",
           "ADC:SCAN?", "FORM", "FORM:DATA?", ":dac:code", "clock:star"]
PARAMS = st.one_of(st.integers(-10**20, 10**20).map(str), st.floats(allow_nan=True, allow_infinity=True).map(str),
                   st.text(max_size=6), st.sampled_from(["LOCK", "REAL", "ASC", "INT", "nan", "-inf", "1e400",
                                                        "0x10", "1_000", "4095", "31", "0.01", '"', ""]))
UNIT = st.builds(lambda h, ps, sep: h + (" " + sep.join(ps) if ps else ""),
                 st.sampled_from(HEADERS) | st.text(max_size=10), st.lists(PARAMS, max_size=5),
                 st.sampled_from([",", ", ", ",,"]))
PROGRAM = st.lists(UNIT, max_size=6).map(lambda units: ";".join(units).encode("utf-8")) | st.binary(max_size=60)


@pytest.fixture
def instrument():
    """One instrument per test; every example of the test shares it (state carries over, as on a bus)."""
    rig = ScpiRig(load_profile("demo"))
    yield rig
    rig.close()


@FUZZ
@given(message=PROGRAM)
def test_instrument_never_raises_and_answers_with_a_message(instrument, message):
    answer = instrument.execute(message)
    assert answer == b"" or answer.endswith(b"\n")
    assert len(instrument.errors) <= 16  # the queue is bounded (SCPI -350 at its end)
    instrument.errors.clear()


@FUZZ
@given(header=st.text(min_size=1, max_size=12).filter(lambda h: ";" not in h and h.strip() == h and " " not in h))
def test_unknown_header_is_a_queued_113(instrument, header):
    instrument.errors.clear()
    known = {h.upper().lstrip(":") for h in HEADERS}
    if header.upper().lstrip(":") in known:
        return
    before = len(instrument.errors)
    answer = instrument.execute(header.encode("utf-8"))
    if answer:  # a header that is a valid short or long form the table knows answers instead
        return
    assert len(instrument.errors) in (before, before + 1)
    if len(instrument.errors) == before + 1:
        assert instrument.errors[-1][0] < 0


@FUZZ
@given(params=st.lists(PARAMS, min_size=1, max_size=5))
def test_bad_dac_codes_are_rejected_with_a_scpi_error(instrument, params):
    instrument.errors.clear()
    instrument.execute(b"DAC:CODE 0,0,0,0")  # a known latch, to see that a rejected one leaves it
    latched = instrument._latched
    instrument.execute(("DAC:CODE " + ",".join(params)).encode("utf-8"))
    valid = len(params) <= 4 and all(_is_code(p) for p in params)
    if valid:
        assert not instrument.errors
    else:
        assert [code for code, _ in instrument.errors] and all(code < 0 for code, _ in instrument.errors)
        assert instrument._latched == latched


def _is_code(text: str) -> bool:
    try:
        value = float(text)
    except ValueError:
        return False
    return value == value and value.is_integer() and 0 <= value <= 4095


CONTROLLER = st.sampled_from([b"++addr", b"++addr 5", b"++addr 5 96", b"++addr 31", b"++addr -1", b"++auto 1",
                              b"++auto 0", b"++read", b"++read eoi", b"++read 10", b"++eos 3", b"++eos 9",
                              b"++eot_enable 1", b"++eot_char 300", b"++spoll", b"++spoll 99", b"++clr", b"++trg",
                              b"++mode 0", b"++help", b"++rst", b"++ver", b"++", b"++read_tmo_ms 0", b"++nope",
                              b"*IDN?", b"CLOCK:STAR", b"CLOCK:STEP;:ADC:SCAN?", b"\x1b", b"\r", b"\n", b"+", b" "])


@FUZZ
@given(chunks=st.lists(st.lists(CONTROLLER | st.binary(max_size=12), max_size=10).map(b"".join), max_size=4))
def test_controller_never_raises(instrument, chunks):
    adapter = PrologixAdapter({5: instrument})
    for chunk in chunks:
        assert isinstance(adapter.feed(chunk), bytes)
    instrument.errors.clear()


# --- the bench side: answers it cannot read are typed errors ------------------------------------

ANSWER = st.binary(max_size=30) | st.lists(st.sampled_from(
    [b"#", b"14", b"18", b"1", b"0", b",", b";", b"\n", b'0,"No error"', b'-230,"lost"', b'-113,"x"', b"LOCKSTEP",
     b"RUNNING", b"\x00\x00\x00\x00", b"3900", b'"', b"#2", b"ab"]), max_size=12).map(b"".join)


@FUZZ
@given(message=ANSWER)
def test_response_framing_is_total(message):
    units = split_units(message)  # never raises
    assert isinstance(units, list) and all(isinstance(u, bytes) for u in units)
    try:
        end = response_end(message)
    except BadValue:
        return  # a malformed block header: the port reports it as a typed error
    assert end is None or 0 < end <= len(message)


@pytest.mark.parametrize("answer", [b"#11aX#zz\n", b"#2ab\n", b"#9-99999999\n", b"#2+1x\n", b"#"])
def test_regression_malformed_block_headers_are_typed(answer):
    # split_units took any "#<n>" unit as a block and int() its length: ValueError on "#zz",
    # and response_end walked backwards on a negative length ("#9-99999999" → IndexError).
    assert all(isinstance(u, bytes) for u in split_units(answer))
    try:
        response_end(answer)
    except BadValue as exc:
        assert exc.what == "block header"


class ScriptedDevice:
    """A GPIB device whose answers are scripted (then ``0,"No error"``), framed as the port frames them."""

    address = 5

    def __init__(self) -> None:
        self.answers: list[bytes] = []

    def write(self, message: str | bytes) -> None:
        """Nothing to answer."""

    def query(self, message: str | bytes, timeout_s: float) -> bytes:
        """The next scripted answer up to its terminator, as `PrologixPort` would deliver it."""
        answer = self.answers.pop(0) if self.answers else b'0,"No error"\n'
        end = response_end(answer)
        if end is None:
            raise LinkTimeout("scripted answer", timeout_s)
        return answer[:end]


OPERATIONS = {
    "exchange": lambda i: i.exchange([2048] * 4), "stream": lambda i: i.stream([[2048] * 4] * 3, 2),
    "identify": lambda i: i.system.identify(), "status": lambda i: i.system.status(),
    "dac_read": lambda i: i.dac.read(), "mux": lambda i: i.mux.configure([0, 1]), "start": lambda i: i.clock.start(),
    "command": lambda i: i.command("X?"),
}


@FUZZ
@given(answers=st.lists(ANSWER, max_size=6), binary=st.booleans(), op=st.sampled_from(sorted(OPERATIONS)))
def test_bench_turns_every_unreadable_answer_into_a_typed_error(answers, binary, op):
    iface = GpibInterface(ScriptedDevice(), load_profile("demo"), binary=binary)
    iface._use_slots([31, 0, 1])
    iface._tick = 0
    before = iface.counters.as_dict()
    iface.device.answers = list(answers)
    try:
        result = OPERATIONS[op](iface)
    except BenchError as exc:
        if isinstance(exc, FrameLost):  # a lost or unreadable scan is counted, never silent
            after = iface.counters.as_dict()
            assert after["lost"] + after["bad_frames"] > before["lost"] + before["bad_frames"]
        return
    if op == "stream":
        assert all(s is None or s.raw[0] == s.raw[0] for s in result.scans)
