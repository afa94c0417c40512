"""The rig's faults (SPEC §5.3) and when they fire; their specs (``mux-slip:rate=0.01``) are
``drivers.fault_spec.FaultSpec``.

Node-level faults are the node's own business (MUX, frames, ADC reference, the node itself);
any other name is handed to the plant (``spike``, ``valve-stick``). Every fault counts how
often it fired so tests can compare injected with detected.
"""

from __future__ import annotations

import numpy as np

from drivers.errors import BadValue
from drivers.fault_spec import FaultSpec, trigger_keys

NODE_FAULTS = {
    "mux-slip": "the multiplexer slips one channel (slot i reads slot i+1) until the bench resynchronises",
    "drop": "a scan frame is lost on the way to the bench",
    "duplicate": "a scan frame is sent twice",
    "delay": "a scan frame is held back and sent after the next one",
    "ref-drift": "the ADC reference drifts: gain=G at once, or rate=R per second (from tick=T if given)",
    "stop": "the node stops answering (no scans, no heartbeats)",
    "error-frame": "a CAN error frame appears on the bus",
}


class Trigger:
    """When a fault fires: ``rate`` (probability per tick), ``tick`` (once), ``every`` (period in ticks).

    Args:
        spec: the fault.
        rng: the node's fault generator (seeded, separate from plant noise).
        extra: parameter names the fault itself takes besides the trigger.
    """

    def __init__(self, spec: FaultSpec, rng: np.random.Generator, extra: set[str] = frozenset()) -> None:
        triggers = set(trigger_keys(spec.name))
        unknown = set(spec.params) - triggers - set(extra)
        if unknown:
            raise BadValue(f"fault {spec.name!r} parameter", sorted(unknown)[0],
                           f"one of {sorted(triggers | set(extra))}")
        self._random = "rate" in triggers
        rate = spec.params.get("rate")
        if self._random and rate is not None and not 0 <= rate <= 1:
            raise BadValue(f"fault {spec.name!r} rate", rate, "a probability per tick in 0..1")
        # A tick never reached or a period of no ticks would arm a fault that never fires.
        for key, least in (("tick", 0), ("every", 1)):
            value = spec.params.get(key)
            if value is not None and not (float(value).is_integer() and value >= least):
                raise BadValue(f"fault {spec.name!r} {key}", value, f"a whole number of ticks ≥ {least}")
        self.spec, self._rng = spec, rng

    def fires(self, tick: int) -> bool:
        """Whether the fault fires at ``tick``."""
        p = self.spec.params
        if "tick" in p and tick == int(p["tick"]):
            return True
        if "every" in p and p["every"] >= 1 and tick > 0 and tick % int(p["every"]) == 0:
            return True
        return self._random and "rate" in p and self._rng.random() < p["rate"]
