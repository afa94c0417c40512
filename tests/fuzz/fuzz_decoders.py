"""Coverage-guided fuzzing of the bench's text decoders with atheris (libFuzzer). Not run in CI.

The hypothesis tests (``tests/test_fuzz_*.py``) are the repeatable gate; this harness is for
long unattended runs that explore what those strategies do not generate. One target per run:

    pip install atheris
    python tests/fuzz/fuzz_decoders.py profile tests/fuzz/corpus-profile -max_total_time=600
    python tests/fuzz/fuzz_decoders.py motion  tests/fuzz/corpus-motion  -max_total_time=600
    python tests/fuzz/fuzz_decoders.py scpi    -max_total_time=600
    python tests/fuzz/fuzz_decoders.py answer  -max_total_time=600

Targets:
    profile  TOML text → `RigProfile.from_mapping` → the plant built and stepped once.
    motion   TOML text → `motion_from_mapping`.
    scpi     bytes → the instrument (`ScpiRig.execute`) and the controller (`PrologixAdapter.feed`).
    answer   bytes → the bench's framing (`response_end`, `split_units`) and one `GpibInterface`
             exchange on that answer.

A corpus directory is created if missing and seeded with the shipped profiles or motions.
Any exception other than `BenchError` (typed errors) and `tomllib.TOMLDecodeError` (not TOML
at all) is a finding: libFuzzer stops and writes the input as ``crash-<sha1>``; reproduce it
with ``python tests/fuzz/fuzz_decoders.py TARGET crash-<sha1>``.
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

import atheris

with atheris.instrument_imports():
    import numpy as np

    from bench.motion.loader import MOTIONS_DIR, motion_from_mapping
    from drivers.errors import BenchError, LinkTimeout
    from drivers.gpib import GpibInterface
    from drivers.profile import RigProfile
    from drivers.transports.gpib import response_end, split_units
    from virtual_rig.gpib_server import PrologixAdapter
    from virtual_rig.plants import make_plant
    from drivers.profiles import HERE as PROFILES_DIR
    from drivers.profiles import load_profile
    from virtual_rig.scpi_rig import ScpiRig

EXPECTED = (BenchError, tomllib.TOMLDecodeError)


def _toml(data: bytes) -> dict | None:
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None


def fuzz_profile(data: bytes) -> None:
    """A profile file: valid (and its plant steps finitely) or a typed error."""
    doc = _toml(data)
    if doc is None:
        return
    try:
        profile = RigProfile.from_mapping(doc, source="fuzz.toml")
        plant = make_plant(profile, 0)
    except BenchError:
        return
    out = plant.step(profile.safe_codes, profile.sample_interval_s)
    if not np.all(np.isfinite(out)):
        raise RuntimeError(f"plant accepted {dict(profile.plant_params)!r} and stepped to a non-finite output")


def fuzz_motion(data: bytes) -> None:
    """A motion file: solved or a typed error."""
    doc = _toml(data)
    if doc is None:
        return
    try:
        with np.errstate(all="ignore"):
            motion_from_mapping(doc, source="fuzz.toml")
    except BenchError:
        return


_instrument: ScpiRig | None = None


def fuzz_scpi(data: bytes) -> None:
    """Program messages and controller lines: never an exception, whatever arrives."""
    global _instrument
    if _instrument is None:
        _instrument = ScpiRig(load_profile("demo"))
    _instrument.execute(data)
    PrologixAdapter({5: _instrument}).feed(data)
    _instrument.errors.clear()


class _OneAnswer:
    """A GPIB device that answers ``answer`` once, then ``0,"No error"``."""

    address = 5

    def __init__(self) -> None:
        self.answer: bytes | None = None

    def write(self, message: str | bytes) -> None:
        """Nothing to answer."""

    def query(self, message: str | bytes, timeout_s: float) -> bytes:
        answer, self.answer = (self.answer, None) if self.answer is not None else (b'0,"No error"\n', None)
        end = response_end(answer)
        if end is None:
            raise LinkTimeout("fuzz answer", timeout_s)
        return answer[:end]


_iface: GpibInterface | None = None


def fuzz_answer(data: bytes) -> None:
    """An instrument's answer: framed, split and delivered, or a typed error."""
    global _iface
    try:
        response_end(data)
    except BenchError:
        pass
    split_units(data)
    if _iface is None:
        _iface = GpibInterface(_OneAnswer(), load_profile("demo"))
        _iface._use_slots([31, 0, 1])
    _iface._tick = 0
    _iface.binary = bool(data[:1] == b"#")
    _iface.device.answer = data
    try:
        _iface.exchange([2048] * 4)
    except BenchError:
        pass


TARGETS = {"profile": (fuzz_profile, PROFILES_DIR), "motion": (fuzz_motion, MOTIONS_DIR),
           "scpi": (fuzz_scpi, None), "answer": (fuzz_answer, None)}


def main() -> None:
    """``fuzz_decoders.py TARGET [CORPUS_DIR] [libFuzzer options]``."""
    if len(sys.argv) < 2 or sys.argv[1] not in TARGETS:
        sys.exit(f"usage: {sys.argv[0]} {{{'|'.join(TARGETS)}}} [CORPUS_DIR] [-libfuzzer_option=...]")
    target, seeds = TARGETS[sys.argv.pop(1)]
    corpus = next((Path(a) for a in sys.argv[1:] if not a.startswith("-")), None)
    if corpus is not None and not corpus.exists():
        corpus.mkdir(parents=True)
        for path in sorted(seeds.glob("*.toml")) if seeds is not None else ():
            (corpus / path.name).write_bytes(path.read_bytes())
    atheris.Setup(sys.argv, target)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
