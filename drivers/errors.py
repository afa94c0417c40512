"""Typed errors of the analogue interface (SPEC §3.2).

Every error says what was expected and what arrived, so an operator reading a log or a
traceback knows which frame, channel or value was wrong without a debugger.
"""

from __future__ import annotations


class BenchError(Exception):
    """Base of every error the drivers raise."""


class BadValue(BenchError, ValueError):
    """A value outside its allowed range: a code, an interval, a channel, a URL.

    Args:
        what: the name of the thing that was wrong (``"dac[2] code"``).
        got: the value that arrived.
        expected: a description of what is allowed (``"0..4095"``).
    """

    def __init__(self, what: str, got: object, expected: str) -> None:
        self.what, self.got, self.expected = what, got, expected
        super().__init__(f"{what}: got {got!r}, expected {expected}")


class ProfileError(BadValue):
    """A rig profile (TOML) that cannot be used; ``what`` names the file and key."""


class LinkTimeout(BenchError, TimeoutError):
    """The node did not answer in time."""

    def __init__(self, waiting_for: str, timeout_s: float) -> None:
        self.waiting_for, self.timeout_s = waiting_for, timeout_s
        super().__init__(f"no {waiting_for} from the node within {timeout_s:.3g} s")


class FrameLost(BenchError):
    """A data frame went missing, arrived twice or out of order.

    Args:
        kind: ``"lost"``, ``"duplicate"`` or ``"out_of_order"``.
        expected_tick: the tick the driver was waiting for.
        got_tick: the tick that arrived (``None`` when nothing arrived).
    """

    def __init__(self, kind: str, expected_tick: int, got_tick: int | None, detail: str = "") -> None:
        self.kind, self.expected_tick, self.got_tick = kind, expected_tick, got_tick
        extra = f" ({detail})" if detail else ""
        super().__init__(f"frame {kind}: expected tick {expected_tick}, got {got_tick}{extra}")


class MuxSlip(BenchError):
    """Slot 0 of a scan did not read the REF channel: the multiplexer is out of step."""

    def __init__(self, tick: int, ref_expected: int, ref_read: int, tolerance: int) -> None:
        self.tick, self.ref_expected, self.ref_read, self.tolerance = tick, ref_expected, ref_read, tolerance
        # A slipped MUX puts another input in slot 0; a reading just off REF is more likely
        # the reference itself drifting past the ratiometric correction (Vernon 6.4.2(i)).
        near = 0 < abs(ref_read - ref_expected) <= 0.1 * ref_expected
        super().__init__(
            f"multiplexer slip at tick {tick}: slot 0 read {ref_read}, expected REF {ref_expected} ± {tolerance}"
            + (f" ({ref_read / ref_expected - 1:+.1%}: or the ADC reference has drifted)" if near else "")
        )


class RigFault(BenchError):
    """The node reported a fault (watchdog trip, error response, node lost)."""

    def __init__(self, reason: str, code: int | None = None) -> None:
        self.reason, self.code = reason, code
        super().__init__(reason if code is None else f"{reason} (code {code})")


class NodeInUse(RigFault):
    """Another bench owns the node (SPEC §14): it refused a configuring command of this one.

    Args:
        node: the node id.
        owner: the owner's session id (what its command frames carry).
    """

    def __init__(self, node: int, owner: int) -> None:
        self.node, self.owner = node, owner
        super().__init__(f"node {node} is in use by another bench (session {owner:#06x})")
