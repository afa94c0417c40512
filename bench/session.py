"""Opening a rig: the embedded virtual node (default) or a node already on a bus.

`open_rig` is the one place that starts the embedded rig; everything above it — runner,
procedures, console, tests — sees only the driver's `CanInterface`, as it would see hardware.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import selectors
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import drivers
from drivers.errors import BadValue, BenchError, LinkTimeout, RigFault
from drivers.face import Identity, profile_crc
from drivers.interface import CanInterface
from drivers.profile import RigProfile
from drivers.scan import Scan
from drivers.profiles import load_profile
from drivers.profiles import shipped as shipped_profiles
from drivers.transports import split_url

if TYPE_CHECKING:
    from virtual_rig.node import RigNode

EMBEDDED = "virtual"
_channel_ids = itertools.count()


def resolve_profile(rig: str | RigProfile, plant_params: Mapping[str, Any] | None = None) -> RigProfile:
    """A profile by name, path or object, with ``plant_params`` merged into its ``[plant]`` table."""
    profile = rig if isinstance(rig, RigProfile) else load_profile(rig)
    if plant_params:
        profile = dataclasses.replace(profile, plant_params=_merge(profile.plant_params, plant_params))
    return profile


def _merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out[key], value) if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) else value
    return out


@dataclass
class RigSession:
    """An open, configured, ticking rig."""

    profile: RigProfile
    iface: CanInterface
    url: str
    first_scan: Scan
    node: RigNode | None = None
    """The embedded node (None when the rig is in another process)."""
    beyond_limits: list[str] = field(default_factory=list)
    """What the inputs of the run being built break of the profile's envelope, each as a
    sentence: filled while a procedure is built with ``--allow-beyond-limits`` (`bench.start`)."""


class EmbeddedNode:
    """A `RigNode` serving in a thread of this process."""

    def __init__(self, url: str, profile: RigProfile, seed: int, faults: Iterable[str], node: int) -> None:
        # Imported here, not at the top: a run on another transport (real hardware) must not
        # load the simulator (numba, the plants) at all. virtual_rig never imports bench.
        from virtual_rig.node import RigNode
        from virtual_rig.plants import make_plant

        bus = drivers.open_bus(url)
        try:
            self.node = RigNode(bus, profile, make_plant(profile, seed), node=node, seed=seed, faults=faults)
        except BaseException:
            bus.shutdown()  # a bad profile or fault spec must not leave the channel open
            raise
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self.node.serve, args=(self._stop,), daemon=True,
                                        name=f"rig-node-{profile.name}")
        self._thread.start()

    def close(self) -> None:
        """Stop the node and wait for its thread."""
        self._stop.set()
        self._thread.join(timeout=5)


def feedback_columns(session: RigSession) -> list[int]:
    """Index of each axis's feedback channel in a scan's codes (the session's scan list).

    Raises:
        BadValue: an axis's feedback channel is not scanned.
    """
    names = [a.name if a else None for a in session.iface.channels]
    try:
        return [names.index(adc.name) for _, adc in session.profile.axes]
    except ValueError:
        raise BadValue("scan list", names, "every axis's feedback channel scanned") from None


def embedded_url(transport: str) -> str:
    """A private channel for an embedded node: bare ``virtual`` gets a unique channel name."""
    if transport == EMBEDDED:
        return f"virtual:embedded-{os.getpid()}-{next(_channel_ids)}"
    return transport


@contextmanager
def open_rig(rig: str | RigProfile = "demo", transport: str = EMBEDDED, *, seed: int = 0, mode: str = "lockstep",
             interval_s: float | None = None, plant_params: Mapping[str, Any] | None = None,
             faults: Iterable[str] = (), node: int = 1, channels: Iterable[int | str] | None = None,
             embedded: bool | None = None, timeout_s: float = 0.5) -> Iterator[RigSession]:
    """Open a rig, configure MUX and clock, start the clock; stop safely on exit.

    Args:
        rig: profile name (``"demo"``), path, or profile object.
        transport: a transport URL; bare ``"virtual"`` is the embedded rig on a private channel.
        seed: seeds the embedded plant's noise and fault generators.
        mode: ``"lockstep"`` or ``"realtime"``.
        interval_s: sample interval, s (default: the profile's).
        plant_params: overrides merged into the profile's ``[plant]`` table.
        faults: fault specs armed on the embedded node from the start.
        node: node id 1..15.
        channels: MUX inputs or names to scan after REF (default: every profile ADC channel).
        embedded: start a node in this process (default: only for bare ``"virtual"``).
        timeout_s: how long a silent link is tolerated, s.
    """
    split_url(transport)  # an unknown scheme fails before anything starts
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise BadValue("seed", seed, "a whole number ≥ 0")
    profile = resolve_profile(rig, plant_params)
    url = embedded_url(transport)
    local = EmbeddedNode(url, profile, seed, faults, node) if (embedded or transport == EMBEDDED) else None
    iface = None
    try:
        iface = drivers.connect(url, profile, node=node, timeout_s=timeout_s)
        check_identity(iface.system.identify(), profile, url)
        iface.mux.configure([a.name for a in profile.adcs] if channels is None else channels)
        iface.clock.configure(profile.sample_interval_s if interval_s is None else interval_s, mode)
        first = iface.clock.start()
        yield RigSession(profile, iface, url, first, local.node if local else None)
    finally:
        if iface is not None:
            safe_stop(iface)
            iface.close()
        if local is not None:
            local.close()


def safe_stop(iface: CanInterface) -> None:
    """DACs to safe codes and the clock stopped; a node that does not answer is left as it is."""
    for step in (iface.system.safe, iface.clock.stop):
        try:
            step()
        except BenchError:
            pass  # the node is gone or faulted: nothing more can be done from here


@contextmanager
def rig_process(rig: str = "demo", transport: str = "udp_multicast", *, seed: int = 0, node: int = 1,
                faults: Iterable[str] = (), ready_timeout_s: float = 20.0,
                fault_record: str | os.PathLike[str] | None = None) -> Iterator[subprocess.Popen]:
    """A `bench rig serve` in its own process; yields once the node answers IDENTIFY as ``rig``.

    The process is stopped with SIGTERM on exit (killed if it does not stop), whatever happens.
    With ``fault_record``, a clean stop leaves the node's fault record there (``bench rig
    serve --fault-record``): what it injected and which scan ticks it spoiled.

    Raises:
        RigFault: the process exited, or a node on ``transport`` answers as another profile
            (at once: waiting would not change it).
        LinkTimeout: no answer within ``ready_timeout_s``.
    """
    where = ["--transport", transport, "--node", str(node)]
    if fault_record is not None:
        where += ["--fault-record", os.fspath(fault_record)]
    proc = _serve_process(rig, where, seed, faults)
    try:
        _wait_ready(proc, resolve_profile(rig), transport, node, ready_timeout_s)
        yield proc
    finally:
        _stop_process(proc)


@contextmanager
def gpib_rig_process(rig: str = "demo", face: str = "tcp:0", *, seed: int = 0, addr: int = 5,
                     faults: Iterable[str] = (), ready_timeout_s: float = 20.0) -> Iterator[str]:
    """``bench rig serve --gpib FACE`` in its own process; yields the ``gpib:`` URL it announces."""
    proc = _serve_process(rig, ["--gpib", face, "--gpib-addr", str(addr)], seed, faults)
    try:
        yield _announced_url(proc, ready_timeout_s)
    finally:
        _stop_process(proc)


def _serve_process(rig: str, where: list[str], seed: int, faults: Iterable[str]) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "bench", "rig", "serve", "--rig", rig, *where, "--seed", str(seed),
           *[f"--fault={f}" for f in faults]]
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _stop_process(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stderr is not None:
        proc.stderr.close()


def _announced_url(proc: subprocess.Popen, timeout_s: float) -> str:
    """The URL in the server's first stderr line, printed once it listens (never waits forever)."""
    deadline = time.monotonic() + timeout_s
    line = b""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stderr, selectors.EVENT_READ)
        while not line.endswith(b"\n"):
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not sel.select(remaining):
                raise LinkTimeout("the rig process's announcement", timeout_s)
            chunk = proc.stderr.read1(4096)
            if not chunk:
                raise RigFault(f"rig process exited with code {proc.wait()}: {line.decode(errors='replace')}")
            line += chunk
    return line.decode().split(" on ", 1)[1].split()[0]


def check_identity(identity: Identity, profile: RigProfile, where: str) -> None:
    """Refuse a node that serves another rig profile than ``profile``, naming both.

    Raises:
        RigFault: the node's profile identity is not ``profile``'s; the message names the
            profile it serves when that is a shipped one.
    """
    if identity.profile_crc != profile_crc(profile):
        served = {profile_crc(load_profile(name)): name for name in shipped_profiles()}.get(identity.profile_crc)
        what = f"rig profile {served!r}" if served else f"an unknown rig profile (identity {identity.profile_crc:#08x})"
        raise RigFault(f"node {identity.node} on {where} serves {what}, not {profile.name!r}: "
                       f"start it with --rig {profile.name} or open it with --rig {served or 'its profile'}")


def _wait_ready(proc: subprocess.Popen, profile: RigProfile, transport: str, node: int, timeout_s: float) -> None:
    """Until the node answers IDENTIFY as ``profile``; at once when it answers as another profile."""
    deadline = time.monotonic() + timeout_s
    with drivers.connect(transport, profile, node=node, timeout_s=0.2) as iface:
        while True:
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
                raise RigFault(f"rig process exited with code {proc.returncode}: {err.strip()[-500:]}")
            try:
                identity = iface.system.identify()
            except (LinkTimeout, RigFault):  # not serving yet: no answer, no heartbeat
                if time.monotonic() > deadline:
                    raise
                continue
            check_identity(identity, profile, transport)  # an answer: the wrong profile will not change
            return
