"""Correlation analysis over whole PRBS periods: circular correlation and impulse response (Groves §3.1.1, App. B3).

With a periodic input and a record of whole periods, circular correlation is exact: there is
no end effect to taper, and the input autocorrelation of a PRBS is two-valued. The impulse
response follows from the Wiener–Hopf equation ``R_uy(k) = Σ g(i) R_uu(k − i)``, solved as a
symmetric Toeplitz system, which stays exact when a bit is held for several samples (the
autocorrelation is then no longer a single spike). :func:`judge_clock` reads from the
correlation whether the PRBS clock suited the plant, as Groves judged his fig. 3.4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from drivers.errors import BadValue

from . import _checks

# The Toeplitz system is refused above this condition number: the input does not excite
# enough frequencies for that many lags, and the "impulse response" would be noise.
_MAX_CONDITION = 1e8


def xcorr(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Circular cross-correlation ``a[k] = Σₜ y[t]·u[t − k] / N`` (Groves's ``corr.m``).

    Args:
        u: input record, 1-D, N samples (pass ``y=u`` for the autocorrelation).
        y: output record, same length.

    Returns:
        float array of N lags, ``a[k] = sum(y * roll(u, k)) / N``.
    """
    u = _checks.signal("u", u)
    y = _checks.signal("y", y)
    if u.size != y.size:
        raise BadValue("y length", y.size, f"the length of u ({u.size})")
    return np.fft.irfft(np.fft.rfft(y) * np.conj(np.fft.rfft(u)), n=u.size) / u.size


def whole_periods(x: np.ndarray, period: int, skip: int = 0) -> np.ndarray:
    """The longest run of whole periods of ``x`` after dropping the first ``skip`` periods.

    Args:
        x: a record, 1-D.
        period: period length (samples).
        skip: whole periods to drop first (the transient before the response is periodic).

    Returns:
        a view of ``x`` whose length is a multiple of ``period``.

    Raises:
        BadValue: when fewer than one whole period remains.
    """
    period = _checks.count("period", period, minimum=1)
    skip = _checks.count("skip", skip)
    usable = (len(x) // period - skip) * period
    if usable < period:
        raise BadValue(
            "record length", len(x), f"at least {skip + 1} whole periods of {period} samples"
        )
    return x[skip * period : skip * period + usable]


def impulse_response(u: np.ndarray, y: np.ndarray, period: int, lags: int, skip: int = 1) -> np.ndarray:
    """Impulse-response estimate from a periodic test, by correlation over whole periods.

    Args:
        u: input record (the PRBS as applied), 1-D.
        y: output record, same length.
        period: PRBS period in samples (``hold·(2ⁿ − 1)``).
        lags: impulse-response samples to estimate, at most ``period``; enough to cover the
            settling time, since the response beyond them is taken as zero.
        skip: leading periods to discard while the plant settles into periodic response.

    Returns:
        ``g[0..lags-1]``, the response (output units per input unit) at 0..lags−1 samples.

    Raises:
        BadValue: mismatched records, too few periods, ``lags`` out of range, or an input that
            does not excite ``lags`` independent directions.
    """
    u = _checks.signal("u", u)
    y = _checks.signal("y", y)
    if u.size != y.size:
        raise BadValue("y length", y.size, f"the length of u ({u.size})")
    period = _checks.count("period", period, minimum=1)
    lags = _checks.count("lags", lags, minimum=1)
    if lags > period:
        raise BadValue("lags", lags, f"at most one period ({period} samples)")
    u = whole_periods(u, period, skip)
    y = whole_periods(y, period, skip)
    # Offsets are not part of the response; a PRBS has a nearly zero mean of its own.
    u = u - u.mean()
    y = y - y.mean()
    r_uu = xcorr(u, u)[:lags]
    r_uy = xcorr(u, y)[:lags]
    if r_uu[0] <= 0:
        raise BadValue("u", "a constant input", "an exciting input such as a PRBS")
    toeplitz = scipy.linalg.toeplitz(r_uu)
    condition = np.linalg.cond(toeplitz)
    if not np.isfinite(condition) or condition > _MAX_CONDITION:
        raise BadValue(
            "lags",
            lags,
            f"fewer lags: the input autocorrelation is singular for {lags} lags "
            f"(condition {condition:.3g})",
        )
    return scipy.linalg.solve_toeplitz(r_uu, r_uy)


# Groves §3.3.1: the bit should be under ½–¼ of the smallest time constant, so a first-order
# rise lasts 2–4 bits at least; his 30 Hz test (response over in 1.5 bits at 2× sampling)
# was too slow and his 100 Hz one (4.5 bits) the most useful. 3 bits lies between them.
MIN_RESPONSE_BITS = 3.0
# A curve has settled when the noise of its tail (std) is under 2 % of its peak, so it stays
# inside a ±5 % band (2.5 σ) after the response, the usual settling band.
MAX_TAIL_PCT = 2.0
# The held PRBS's spectrum is flat (within 1 dB) to a quarter of the clock (Groves §3.3.1).
FLAT_BAND_PER_CLOCK = 0.25
# Above twice the band of interest most of the test's power drives frequencies the loop
# hardly passes, so each bit moves the output little ("the output response amplitude
# decreases", Groves §3.4).
FAST_BAND_RATIO = 2.0
# A sample of the impulse response counts while it is above this share of the peak.
SIGNIFICANT_SHARE = 0.1

CLOCK_VERDICTS = ("too slow", "too fast", "suitable")
"""Verdicts of :func:`judge_clock`."""


def significant_length(response: np.ndarray, share: float = SIGNIFICANT_SHARE) -> int:
    """Samples of the contiguous run around the peak where ``|response|`` exceeds ``share`` of the peak.

    Args:
        response: an impulse response or correlation curve, 1-D (lags 0, 1, …).
        share: threshold as a fraction of the peak magnitude, 0 < share < 1.

    Returns:
        the run's length in samples (0 for an all-zero response). Noise beyond the run, past
        a sample under the threshold, does not count.
    """
    response = np.abs(_checks.signal("response", response))
    if not 0 < share < 1:
        raise BadValue("significant share", share, "between 0 and 1")
    peak_at = int(np.argmax(response))
    threshold = share * response[peak_at]
    if threshold <= 0:
        return 0
    below = response <= threshold
    after = np.nonzero(below[peak_at:])[0]
    before = np.nonzero(below[:peak_at])[0]
    end = peak_at + (int(after[0]) if after.size else response.size - peak_at)
    start = int(before[-1]) + 1 if before.size else 0
    return end - start


@dataclass(frozen=True)
class ClockJudgement:
    """Whether a PRBS clock suited the plant, judged from the correlation as Groves did (§3.4)."""

    verdict: str
    """``"too slow"``, ``"too fast"`` or ``"suitable"``."""
    response_samples: int
    """Samples over which the impulse-response estimate is significant (:func:`significant_length`)."""
    response_bits: float
    """The same in PRBS bits (samples / hold)."""
    flat_band_hz: float
    """Band over which the test's spectrum is flat, a quarter of the clock (Hz)."""
    highest_hz: float
    """Highest frequency of interest (Hz)."""
    tail_pct: float | None
    """Noise (std) of the correlation curve past the response, % of its peak; None when the
    curve has no peak (no correlation at all)."""
    reason: str
    """One sentence: what the correlation shows and what to change."""

    def summary(self) -> dict:
        """Plain JSON types."""
        return {"verdict": self.verdict, "response_samples": self.response_samples,
                "response_bits": self.response_bits, "flat_band_hz": self.flat_band_hz,
                "highest_hz": self.highest_hz, "tail_pct": self.tail_pct, "reason": self.reason}


def judge_clock(impulse: np.ndarray, tail_pct: float | None, hold: float, clock_hz: float,
                highest_hz: float) -> ClockJudgement:
    """Judge a PRBS clock from the test's correlation, Groves's way (fig. 3.4).

    Too slow: the response is over within a few samples — fewer than
    :data:`MIN_RESPONSE_BITS` bits — and the flat band (clock/4) falls short of the band of
    interest; the curve then shows the bit, not the plant. Too fast: the correlation curve
    does not settle (tail noise above :data:`MAX_TAIL_PCT` of its peak, or no correlation)
    while the flat band exceeds :data:`FAST_BAND_RATIO` × the band of interest, so the
    output to each bit is small. Otherwise suitable.

    Args:
        impulse: impulse-response estimate by correlation (:func:`impulse_response`), lags 0, 1, ….
        tail_pct: std of Groves's curve ``R_uy(k)/R_uu(0)`` past the settling time, % of its
            peak; None when the curve has no peak.
        hold: samples per PRBS bit (sample rate / clock).
        clock_hz: PRBS clock (Hz).
        highest_hz: highest frequency of interest (Hz); Groves's 30 Hz.

    Returns:
        the judgement with its figures.
    """
    hold = _checks.positive("hold", hold)
    clock_hz = _checks.positive("clock_hz", clock_hz)
    highest_hz = _checks.positive("highest_hz", highest_hz)
    samples = significant_length(impulse)
    bits = samples / hold
    flat = FLAT_BAND_PER_CLOCK * clock_hz
    settled = tail_pct is not None and tail_pct <= MAX_TAIL_PCT
    tail_text = "no correlation" if tail_pct is None else f"tail noise {tail_pct:.2g} % of the peak"
    if bits < MIN_RESPONSE_BITS and flat < highest_hz:
        verdict = "too slow"
        reason = (f"clock {clock_hz:.3g} Hz too slow: the response is over within {samples} samples "
                  f"({bits:.2g} bits, under {MIN_RESPONSE_BITS:g}) and the spectrum is flat only to "
                  f"{flat:.3g} Hz of the {highest_hz:.3g} Hz of interest: raise the clock")
    elif not settled and flat > FAST_BAND_RATIO * highest_hz:
        verdict = "too fast"
        limit = "" if tail_pct is None else f", over {MAX_TAIL_PCT:g} %"
        reason = (f"clock {clock_hz:.3g} Hz too fast: the correlation does not settle ({tail_text}{limit}) "
                  f"with the spectrum flat to {flat:.3g} Hz, past "
                  f"{FAST_BAND_RATIO:g} × the {highest_hz:.3g} Hz of interest: lower the clock")
    else:
        verdict = "suitable"
        reason = (f"clock {clock_hz:.3g} Hz suitable: the response lasts {samples} samples ({bits:.2g} bits) "
                  f"and the correlation settles ({tail_text})")
    return ClockJudgement(verdict, samples, bits, flat, highest_hz, tail_pct, reason)
