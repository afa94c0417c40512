"""Draw docs/figures/clock-study.png: Groves's fig. 3.4 clock study on the simulated mill.

``identify`` at a 30, 100 and 300 Hz PRBS clock, each sampled at twice its clock as Groves did
(60, 200, 600 Hz), seeds 0–2, lockstep; one panel per clock with the correlation curve
``R_uy(k)/R_uu(0)`` against the lag and the clock judgement identify reports, and below it the
same curve as % of its peak, zoomed on the tail (whether it settles inside ±5 %).

Run: ``PYTHONPATH=$PWD python docs/figures/clock_study.py`` (about 15 s).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from bench.procedures.identify import Identify, IdentifySettings  # noqa: E402
from bench.runner import Runner  # noqa: E402
from bench.session import open_rig  # noqa: E402

CLOCKS_HZ = (30.0, 100.0, 300.0)
SEEDS = (0, 1, 2)
OUT = Path(__file__).with_name("clock-study.png")


def run(clock_hz: float, seed: int) -> tuple[float, dict]:
    """The sample rate (Hz) and identify's result for a clock sampled at twice its rate."""
    interval_s = round(1e6 / (2 * clock_hz)) * 1e-6  # the node's clock has 1 µs steps
    with open_rig("mill", seed=seed, interval_s=interval_s) as rig:
        (dac, feedback), = rig.profile.axes
        sample_hz = 1 / rig.iface.interval_s
        proc = Identify(IdentifySettings(clock_hz=sample_hz / 2), dac, feedback, sample_hz,
                        list(rig.iface.channels), [dac.safe_code])
        return sample_hz, Runner(rig, proc).run()


def main() -> None:
    fig, grid = plt.subplots(2, len(CLOCKS_HZ), figsize=(12, 6), sharey="row", height_ratios=(3, 2))
    for ax, tail_ax, clock_hz in zip(grid[0], grid[1], CLOCKS_HZ):
        verdicts = []
        for seed in SEEDS:
            sample_hz, result = run(clock_hz, seed)
            curve = np.asarray(result["correlation"])
            lag_ms = 1e3 * np.arange(curve.size) / sample_hz
            ax.plot(lag_ms, curve, marker="." if clock_hz < 100 else None, lw=1, label=f"seed {seed}")
            tail_ax.plot(lag_ms, 100 * curve / np.max(np.abs(curve)), lw=1)
            verdicts.append(result["clock"])
        judged = verdicts[0]
        ax.set_title(f"clock {clock_hz:g} Hz, sampled {sample_hz:.0f} Hz: {judged['verdict']}\n"
                     f"response {judged['response_samples']} samples ({judged['response_bits']:.2g} bits), "
                     f"tail {judged['tail_pct']:.2g} %", fontsize=9)
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.grid(alpha=0.3)
        for band in (-5.0, 5.0):
            tail_ax.axhline(band, color="0.4", lw=0.7, ls="--")
        tail_ax.set_ylim(-10, 10)
        tail_ax.set_xlabel("lag (ms)")
        tail_ax.grid(alpha=0.3)
    grid[0, 0].set_ylabel("R_uy(k) / R_uu(0)  (µm per µm)")
    grid[1, 0].set_ylabel("% of the peak (±5 % dashed)")
    grid[0, 0].legend(fontsize=8)
    fig.suptitle("Simulated mill, identify ±25 µm, 9-stage PRBS: Groves fig. 3.4's clock study", fontsize=10)
    fig.tight_layout()
    fig.savefig(OUT, dpi=110)


if __name__ == "__main__":
    main()
