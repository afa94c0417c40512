"""Outside clients, unmodified: PyVISA (pyvisa-py's Prologix resources) and pymeasure's PrologixAdapter.

The rig is served by a Prologix-compatible controller on a real pseudo-terminal and a real
loopback TCP port; the clients open it as they would open a Prologix GPIB-USB or -ETHERNET.
"""

from __future__ import annotations

import pytest

pyvisa = pytest.importorskip("pyvisa", reason="PyVISA is in the [test] extra")
pytest.importorskip("pyvisa_py", reason="pyvisa-py (the @py backend) is in the [test] extra")
pymeasure_adapters = pytest.importorskip("pymeasure.adapters", reason="pymeasure is in the [test] extra")

from pymeasure.instruments import Instrument  # noqa: E402

from virtual_rig.gpib_server import GpibServer  # noqa: E402
from drivers.profiles import load_profile  # noqa: E402
from virtual_rig.scpi_rig import ScpiRig  # noqa: E402

DEMO = load_profile("demo")
IDN = "HIL-BENCH,VIRTUAL RIG DEMO,NODE 1,PROTOCOL 1"


@pytest.fixture
def server():
    """Two demo rigs at GPIB addresses 5 and 6 behind one controller, on a pty and on loopback TCP."""
    srv = GpibServer({5: ScpiRig(DEMO, seed=4), 6: ScpiRig(DEMO, seed=5)})
    pty, port = srv.open_pty(), srv.open_tcp(0)
    srv.start()
    yield {"PRLGX-ASRL": f"PRLGX-ASRL0::{pty}::INTFC", "PRLGX-TCPIP": f"PRLGX-TCPIP0::127.0.0.1::{port}::INTFC",
           "ASRL": f"ASRL{pty}::INSTR", "TCPIP": f"TCPIP::127.0.0.1::{port}::SOCKET"}
    srv.close()


@pytest.mark.parametrize("kind", ["PRLGX-TCPIP", "PRLGX-ASRL"])
def test_pyvisa_opens_the_rig_reads_idn_writes_a_dac_code_steps_and_scans(server, kind):
    rm = pyvisa.ResourceManager("@py")
    controller = rm.open_resource(server[kind])
    try:
        rig = rm.open_resource("GPIB0::5::INSTR")
        rig.timeout = 2000
        assert rig.query("*IDN?").strip() == IDN
        rig.write("*RST;:MUX:SCAN 0,1;:CLOCK:STAR")
        rig.write("DAC:CODE 3000,2048")
        rig.write("CLOCK:STEP")
        tick, ref, y0, y1 = (int(v) for v in rig.query("ADC:SCAN?").split(","))
        assert (tick, ref) == (1, DEMO.ref_code) and y0 > 2100  # the plant answered the step
        assert rig.query("DAC:CODE?").strip() == "3000,2048,2048,2048"
        rig.write("FORM:DATA INT")
        assert rig.query_binary_values("ADC:SCAN?", datatype="I", is_big_endian=False) == [tick, ref, y0, y1]
        rig.write("FORM:DATA ASC;:DAC:CODE 9999")
        assert rig.query("SYST:ERR?").startswith('-222,"Data out of range')
        assert rig.query("SYST:ERR?").strip() == '0,"No error"'
        rig.write("CLOCK:STOP")
        rig.close()
    finally:
        controller.close()
        rm.close()


@pytest.mark.parametrize("kind", ["ASRL", "TCPIP"])
def test_pymeasure_prologix_adapter_does_the_same_and_shares_its_port_between_addresses(server, kind):
    adapter = pymeasure_adapters.PrologixAdapter(server[kind], 5, visa_library="@py", gpib_read_timeout=200,
                                                 read_termination="\n")
    try:
        assert adapter.version.startswith("Prologix GPIB-ETHERNET compatible")
        rig = Instrument(adapter, "demo rig", includeSCPI=False)
        other = Instrument(adapter.gpib(6), "second rig", includeSCPI=False)
        assert rig.ask("*IDN?") == IDN
        rig.write("*RST;:MUX:SCAN 0,1;:CLOCK:STAR;:DAC:CODE 1000,2048;:CLOCK:STEP;:CLOCK:STEP")
        other.write("*RST;:CLOCK:STAR")
        assert rig.values("DAC:CODE?") == [1000, 2048, 2048, 2048]
        tick, ref, y0, _ = rig.values("ADC:SCAN?")
        assert (tick, ref) == (2, DEMO.ref_code) and y0 < 2000
        assert other.values("CLOCK:TICK?") == [0]  # the other address has its own rig
        rig.write("CLOCK:FOO")
        assert rig.ask("SYST:ERR?").startswith('-113,"Undefined header')
        rig.write("CLOCK:STOP")
        other.write("CLOCK:STOP")
    finally:
        adapter.close()
