"""The decaying window of the self-learning update (Vernon ch. 6.2.2, fig. 6.2).

The change made to the tuned command is weighted by a window that is 1 at the datum sample
and decays exponentially to the end of the tuned segment, ``w = exp(−a·(i − d)/(N − d))``.
Vernon evaluated it from a coarse look-up table with linear interpolation (exponentials were
slow on an 8086); we keep that, so the same table drives a run and its analysis. The tail
never reaches zero by itself: the update rounds each change to whole codes, and changes of
less than half a code vanish, which tapers the tuned command into the untuned one after it.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.errors import BadValue

DEFAULT_DECAY = 2.0
"""Exponent ``a`` at the segment end: the window falls to e⁻² ≈ 14 % there."""
DEFAULT_POINTS = 9
"""Nodes of the coarse look-up table, evenly spaced from the datum to the segment end."""


def window_table(decay: float = DEFAULT_DECAY, points: int = DEFAULT_POINTS) -> np.ndarray:
    """The look-up table: ``exp(−decay·x)`` at ``points`` evenly spaced x in [0, 1].

    Args:
        decay: exponent at the segment end (≥ 0; 0 gives a flat window).
        points: number of table nodes, ≥ 2.

    Raises:
        BadValue: a negative or non-finite decay, or fewer than two nodes.
    """
    if not isinstance(decay, (int, float)) or not math.isfinite(decay) or decay < 0:
        raise BadValue("window decay", decay, "a finite number ≥ 0")
    if isinstance(points, bool) or not isinstance(points, int) or points < 2:
        raise BadValue("window look-up table points", points, "a whole number ≥ 2")
    return np.exp(-decay * np.linspace(0.0, 1.0, points))


def window(length: int, datum: int, table: np.ndarray) -> np.ndarray:
    """Window weights over a segment of ``length`` samples for the datum at offset ``datum``.

    Weights are 0 before the datum, 1 at it, and follow ``table`` (interpolated linearly)
    from the datum (x = 0) to the segment's last sample (x = 1).

    Args:
        length: samples in the tuned segment, ≥ 1.
        datum: offset of the datum sample within the segment, 0 ≤ datum < length.
        table: the look-up table of :func:`window_table`.

    Returns:
        float array (length,).

    Raises:
        BadValue: a datum outside the segment.
    """
    if not 0 <= datum < length:
        raise BadValue("window datum", datum, f"an offset in 0..{length - 1}")
    weights = np.zeros(length)
    span = length - 1 - datum
    if span == 0:
        weights[datum] = 1.0
        return weights
    x = np.arange(span + 1) / span
    weights[datum:] = np.interp(x, np.linspace(0.0, 1.0, len(table)), table)
    return weights
