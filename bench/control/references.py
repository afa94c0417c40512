"""Reference waveforms for the self-tuning loop (SPEC §7.3, Groves App. B8 ``bubble_k.m``).

Groves's menu at 200 Hz: a ±1 square wave at 4 Hz (25 samples each level), a sine, the
PRBS of a 9-stage register at a 100 Hz clock, low-amplitude white noise, and a step after
100 samples. Here every level is ``amplitude`` in the units of the loop (µm on the mill).
"""

from __future__ import annotations

import enum

import numpy as np

from drivers.errors import BadValue

from . import _checks
from .prbs import PrbsTest


class Reference(enum.Enum):
    """The reference waveforms of SPEC §7.3."""

    SQUARE = "square"
    SINE = "sine"
    PRBS = "prbs"
    NOISE = "noise"
    STEP = "step"


def reference_waveform(kind: Reference | str, samples: int, fs: float = 200.0, amplitude: float = 10.0,
                       hz: float = 4.0, step_at: int = 100, seed: int = 0) -> np.ndarray:
    """A reference record.

    Args:
        kind: a :class:`Reference` or its name.
        samples: record length.
        fs: sample rate (Hz).
        amplitude: level of the square wave, sine and PRBS, final value of the step, and
            standard deviation of the noise (units of the loop, e.g. µm).
        hz: frequency of the square wave and sine (Hz); the square wave must have a whole
            number of samples per half period.
        step_at: sample at which the step rises.
        seed: seed of the noise.

    Returns:
        float array of ``samples`` values.

    Raises:
        BadValue: an unknown kind or settings that cannot make the waveform.
    """
    try:
        kind = Reference(kind)
    except ValueError:
        raise BadValue("reference waveform", kind, " / ".join(r.value for r in Reference)) from None
    samples = _checks.count("samples", samples, minimum=1)
    fs = _checks.positive("sample rate (Hz)", fs)
    amplitude = _checks.positive("reference amplitude", amplitude)
    k = np.arange(samples)
    if kind is Reference.SQUARE or kind is Reference.SINE:
        hz = _checks.positive("reference frequency (Hz)", hz)
        if kind is Reference.SINE:
            return amplitude * np.sin(2 * np.pi * hz * k / fs)
        half = fs / (2 * hz)
        if abs(half - round(half)) > 1e-9 * half or round(half) < 1:
            # Suggest the nearest frequency that fits, a whole number of Hz where one does.
            fits = fs / (2 * np.arange(1, 4 * max(1, round(half)) + 2))
            whole = fits[np.isclose(fits, np.round(fits))]
            pool = whole if whole.size else fits
            nearest = pool[np.argmin(np.abs(pool - hz))]
            raise BadValue("square-wave frequency (Hz)", hz,
                           f"a whole number of samples per half period at {fs:g} Hz sampling (this is "
                           f"{half:g}), e.g. {nearest:g} Hz")
        return amplitude * np.where((k // round(half)) % 2 == 0, 1.0, -1.0)
    if kind is Reference.PRBS:
        test = PrbsTest(register=9, clock_hz=fs / 2, sample_hz=fs, amplitude=amplitude,
                        periods=-(-samples // (2 * 511)))
        return test.signal()[:samples]
    if kind is Reference.NOISE:
        return amplitude * np.random.default_rng(seed).normal(size=samples)
    step_at = _checks.count("step_at", step_at)
    return np.where(k >= step_at, amplitude, 0.0)
