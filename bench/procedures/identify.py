"""`identify`: a PRBS test on one rig channel, then an ARX model by least squares (SPEC §7.3, Groves §3).

Two open-loop cycles: the first plays the estimation record, the second a validation record
(the same test started half a period later, so its input differs). Each record is
``settle_periods`` periods the response needs to become periodic, then ``periods`` whole
periods that are kept. After the second cycle the library does the analysis
(:func:`~bench.control.identify_arx`): offsets removed, order and delay chosen by the
information criterion, the simulated output of the model compared with the validation
record (cross-validation fit, %), and the model's frequency response with the data's. The
correlation estimate of the impulse response (:func:`~bench.control.impulse_response`) is
compared with the model's own impulse response: the two are independent estimates, so
their mismatch is how noisy the correlation is (Groves's non-integer clock ratio, §3.3.2).

Alignment: ``u(t)`` is the code sent at tick t and ``y(t)`` the feedback read when it was sent
(the scan of the previous tick), the self-tuner's convention, so a zero-order-hold plant has
delay ``nk = 1``. A monitored channel (the mill's servo-valve current) tells whether the test
drove the actuator into its limit.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from bench.control import (ArxIdentification, PrbsTest, arx_simulate, identify_arx, impulse_response, judge_clock,
                           prbs_sampled, xcorr)
from bench.control.identification import CRITERIA
from bench.procedures.base import Attachment, CycleData, CyclePlan
from bench.procedures.inputs import LoopOptions, hold_codes, loop_axis
from bench.procedures.spec import Figure, ProcedureSpec, SettingError, Verdict, number, setting, whole, whole_list
from drivers.errors import BadValue
from drivers.profile import AdcChannel, DacChannel

if TYPE_CHECKING:
    from bench.session import RigSession
    from bench.start import RunSettings

SELECTIONS = ("validation", "criterion")
"""Order-selection rules of `IdentifySettings.select`."""

MODEL_MEDIA_TYPE = "application/json"
"""Media type of the saved model (file and run-log attachment)."""


@dataclass(frozen=True)
class IdentifySettings:
    """Settings of `Identify`; the defaults are Groves's successful test (§3.4).

    Attributes:
        register: PRBS shift-register length, 2..11 except 8.
        clock_hz: PRBS clock (Hz); the sample rate must be an integer multiple of it unless
            ``fractional_clock``.
        amplitude: PRBS level, ± this about ``offset`` (units of the input channel).
        periods: whole periods kept per record.
        settle_periods: leading periods of each record discarded while the response settles.
        offset: the operating point the PRBS is centred on (units of the input channel).
        na_values: A orders searched.
        nk_values: delays searched (samples).
        nb_values: B lengths searched; None ties nb to na (Groves's ARX(n, n)).
        criterion: information criterion ranking the structures (``mdl``, ``aic``, ``fpe``).
        select: ``"validation"`` — Groves's rule (§3.4): the structure with the fewest parameters
            whose validation fit is within ``fit_margin`` of the best, ties broken by the
            criterion; coloured disturbances keep lowering the loss at every order, so the
            criterion alone drifts to the largest order tried. ``"criterion"``: the
            criterion's choice.
        fit_margin: validation-fit margin of the ``"validation"`` rule (percentage points).
        max_hz: highest frequency of the model/data frequency-response comparison (Hz), also
            the highest frequency of interest in the test-design advice.
        settling_s: expected settling time of the loop (s), for the test-design advice (the
            period should be longer).
        lags: impulse-response samples estimated by correlation; None for 0.2 s worth (the
            mill loop settles in about 50 ms).
        min_fit_pct: cross-validation fit below which the verdict is ``poor-fit`` (%).
        fractional_clock: play a clock that is not an integer fraction of the sample rate
            (each bit then lasts a varying number of samples), to show why it is refused.
        saturation: ``(ADC channel, limit)`` monitored for actuator saturation, or None.
        max_saturated_pct: share of a record's samples at the monitor's limit above which the
            test is ``saturated`` (%): the loop was then not the linear one the model describes.
    """

    register: int = 9
    clock_hz: float = 100.0
    amplitude: float = 25.0
    periods: int = 2
    settle_periods: int = 1
    offset: float = 0.0
    na_values: Sequence[int] = (1, 2, 3, 4, 5, 6)
    nk_values: Sequence[int] = (1, 2, 3)
    nb_values: Sequence[int] | None = None
    criterion: str = "mdl"
    select: str = "validation"
    fit_margin: float = 0.5
    max_hz: float = 30.0
    settling_s: float = 0.1
    lags: int | None = None
    min_fit_pct: float = 60.0
    fractional_clock: bool = False
    saturation: tuple[str, float] | None = None
    max_saturated_pct: float = 5.0

    def __post_init__(self) -> None:
        _whole("PRBS periods", self.periods)
        _whole("settle periods", self.settle_periods)
        if self.lags is not None:
            _whole("impulse-response lags", self.lags)
        _positive("max_hz", self.max_hz)
        _positive("settling_s", self.settling_s)
        _positive("PRBS clock (Hz)", self.clock_hz)
        for what, value in (("PRBS offset", self.offset), ("min_fit_pct", self.min_fit_pct)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise BadValue(what, value, "a finite number")
        if self.select not in SELECTIONS:
            raise BadValue("order selection", self.select, " or ".join(SELECTIONS))
        if isinstance(self.fit_margin, bool) or not isinstance(self.fit_margin, (int, float)) \
                or not 0 <= self.fit_margin < 100:
            raise BadValue("fit margin", self.fit_margin, "0 ≤ margin < 100 percentage points")
        if self.criterion not in CRITERIA:
            raise BadValue("information criterion", self.criterion, " or ".join(CRITERIA))
        if self.saturation is not None:
            _positive(f"saturation limit of {self.saturation[0]}", self.saturation[1])


def _whole(what: str, n: object, minimum: int = 1) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < minimum:
        raise BadValue(what, n, f"a whole number ≥ {minimum}")
    return int(n)


def _positive(what: str, x: object) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)) \
            or not math.isfinite(x) or x <= 0:
        raise BadValue(what, x, "a positive finite number")
    return float(x)


def clock_from_hold(hold: object, sample_hz: float) -> float:
    """The PRBS clock (Hz) of a bit held ``hold`` samples at ``sample_hz``.

    Raises:
        BadValue: a hold that is not a positive whole number of samples.
    """
    if isinstance(hold, bool) or not isinstance(hold, (int, float)) or not math.isfinite(hold) \
            or hold != int(hold) or hold < 1:
        raise BadValue("PRBS hold", hold, "a positive whole number of samples per bit")
    return sample_hz / int(hold)


def _chosen(search: ArxIdentification, select: str, margin: float) -> tuple[int, int, int]:
    """The structure the selection rule picks from the searched candidates (best criterion first)."""
    validated = [c for c in search.candidates if c.fit_pct is not None]
    if select == "criterion" or not validated:
        return search.order
    best = max(c.fit_pct for c in validated)
    good = [c for c in validated if c.fit_pct >= best - margin]
    # min() keeps the first of equals, and the candidates come best criterion first.
    return min(good, key=lambda c: c.order[0] + c.order[1]).order


@dataclass
class _Record:
    u: np.ndarray
    y: np.ndarray
    monitor: np.ndarray | None


@dataclass
class _Outcome:
    model: ArxIdentification
    figures: dict[str, Any]


class Identify:
    """PRBS identification of the loop from ``dac`` to ``feedback``.

    Args:
        settings: the test and the analysis.
        dac: the input channel (an axis of the rig).
        feedback: the output channel read back.
        sample_hz: the rig's sample rate (Hz).
        scanned: the scanned ADC channels in scan order (the columns of `CycleData.adc`);
            the feedback and the saturation monitor are read from there.
        hold_codes: the code of every axis while the test runs (one per axis); the test
            axis's entry is replaced by the PRBS.
        axis: index of ``dac`` among the rig's axes (column of the command table).

    Raises:
        BadValue: a test that cannot be run: register, clock/sample-rate ratio, amplitude
            below half a code or beyond the channel's limits, an unscanned monitor channel.
    """

    name = "identify"

    def __init__(self, settings: IdentifySettings, dac: DacChannel, feedback: AdcChannel, sample_hz: float,
                 scanned: Sequence[AdcChannel | None], hold_codes: Sequence[int], axis: int = 0) -> None:
        self.settings = s = settings
        self.dac, self.feedback, self.axis = dac, feedback, axis
        self.sample_hz = _positive("sample rate (Hz)", sample_hz)
        if s.fractional_clock:
            # The checks of a regular test, except the ratio: each bit lasts a varying number of samples.
            PrbsTest(s.register, self.sample_hz, self.sample_hz, s.amplitude, s.periods)
            if s.clock_hz > self.sample_hz:
                raise BadValue("PRBS clock (Hz)", s.clock_hz, f"at most the sample rate {self.sample_hz:g} Hz")
            self.period = int(round((2**s.register - 1) * self.sample_hz / s.clock_hz))
            total = (s.settle_periods + s.periods) * self.period
            levels = prbs_sampled(s.register, s.clock_hz, self.sample_hz, total + self.period // 2)
        else:
            test = PrbsTest(s.register, s.clock_hz, self.sample_hz, s.amplitude, s.settle_periods + s.periods + 1)
            self.period = test.period_samples
            total = (s.settle_periods + s.periods) * self.period
            levels = test.signal()[: total + self.period // 2] / s.amplitude
        self.advice = [] if s.fractional_clock else test.advice(s.settling_s, s.max_hz)
        """Groves's design rules (§3.3.1) this test breaks, one sentence each."""
        self.hold = self.sample_hz / s.clock_hz
        """Samples per PRBS bit (not whole with ``fractional_clock``)."""
        self.lags = min(max(1, round(0.2 * self.sample_hz)), self.period // 2) if s.lags is None else s.lags
        """Impulse-response samples estimated."""
        if self.lags > self.period // 2:
            raise BadValue("impulse-response lags", self.lags,
                           f"at most half a PRBS period ({self.period // 2} samples)")
        if s.amplitude < 0.5 * abs(dac.cal.slope):
            raise BadValue("PRBS amplitude", s.amplitude,
                           f"at least half a code of {dac.name} ({0.5 * abs(dac.cal.slope):.4g} {dac.unit})")
        self._tables = []
        for start in (0, self.period // 2):  # the validation record starts half a period on
            codes = np.rint(dac.cal.to_code(s.offset + s.amplitude * levels[start : start + total])).astype(np.int64)
            low, high = int(codes.min()), int(codes.max())
            if low < dac.min_code or high > dac.max_code:
                # In the channel's units, as --offset and --amplitude are given (rad on a robot
                # axis, µm on the mill): the codes alone do not tell the operator what to change.
                ends = dac.value_range
                raise BadValue(f"PRBS offset ± amplitude on {dac.name}",
                               f"{s.offset:g} ± {s.amplitude:g} {dac.unit}",
                               f"within the channel's limits, {ends[0]:.4g}..{ends[1]:.4g} {dac.unit} "
                               f"(codes {dac.min_code}..{dac.max_code}; this test needs {low}..{high}): "
                               f"set --offset and --amplitude in {dac.unit}")
            table = np.tile(np.asarray(hold_codes, dtype=np.int64), (total, 1))
            table[:, axis] = codes
            self._tables.append(table)
        names = [c.name if c is not None else None for c in scanned]
        if feedback.name not in names:
            raise BadValue("feedback channel", feedback.name, f"a scanned channel, one of {names}")
        self._feedback_column = names.index(feedback.name)
        self._monitor: tuple[int, AdcChannel] | None = None
        if s.saturation is not None:
            if s.saturation[0] not in names:
                raise BadValue("saturation channel", s.saturation[0], f"a scanned channel, one of {names}")
            k = names.index(s.saturation[0])
            self._monitor = (k, scanned[k])
        self._records: list[_Record] = []
        self._outcome: _Outcome | None = None
        self._messages: list[tuple[str, dict[str, Any]]] = []

    # --- the procedure protocol ------------------------------------------------------------
    def plan_cycle(self, cycle: int) -> CyclePlan:
        """Cycle 0 the estimation record, cycle 1 the validation record (repeated if spoiled)."""
        return CyclePlan(table=self._tables[len(self._records)])

    def finish_cycle(self, data: CycleData) -> dict[str, Any]:
        """Keep the record; after the validation record, identify and validate the model."""
        s = self.settings
        keep = slice(s.settle_periods * self.period, (s.settle_periods + s.periods) * self.period)
        # y(t) is the scan read when u(t) was sent: the response row of the tick before.
        shifted = slice(keep.start - 1, keep.stop - 1)
        u = self.dac.cal.to_value(data.command[keep, self.axis])
        # The feedback channel's own codes and calibration (`CycleData.adc`), whatever scale
        # the runner puts `response` on.
        y = self.feedback.cal.to_value(data.adc[shifted, self._feedback_column])
        monitor = None
        if self._monitor is not None:
            column, channel = self._monitor
            monitor = channel.cal.to_value(data.adc[shifted, column])
        self._records.append(_Record(u, y, monitor))
        which = "estimation" if len(self._records) == 1 else "validation"
        summary: dict[str, Any] = {"record": which, "samples": int(u.size)}
        trace = {"record": which, "u": u.tolist(), "y": y.tolist(), "unit_u": self.dac.unit,
                 "unit_y": self.feedback.unit}
        if monitor is not None:
            summary.update(self._saturation(monitor))
            trace[self.settings.saturation[0]] = monitor.tolist()
        self._messages = [("trace", trace)]
        if len(self._records) == 2:
            self._outcome = self._analyse()
            summary.update({k: self._outcome.figures[k] for k in ("order", "fit_pct", "fit_pct_estimation")})
            self._messages.append(("model", self._model_message()))
        return summary

    def messages(self) -> list[tuple[str, dict[str, Any]]]:
        """This cycle's record (``trace``) and, at the end, the model (``model``); drained once."""
        out, self._messages = self._messages, []
        return out

    @property
    def done(self) -> bool:
        """After the validation record has been analysed."""
        return self._outcome is not None

    def result(self) -> dict[str, Any]:
        """The model, its figures and the verdict with its reason (see `VERDICTS`, checked in that order)."""
        if self._outcome is None:
            return {"verdict": "incomplete", "records": len(self._records)}
        verdict, reason = self._judge(self._outcome.figures)
        saturated = [f.get("monitor_at_limit_pct") for f in
                     (self._outcome.figures.get(f"saturation_{r}") for r in ("estimation", "validation")) if f]
        return {"verdict": verdict, "verdict_reason": reason, **self._outcome.figures,
                "saturated_pct": max(saturated) if saturated else None,
                "max_saturated_pct": self.settings.max_saturated_pct, "min_fit_pct": self.settings.min_fit_pct}

    def _judge(self, figures: dict[str, Any]) -> tuple[str, str]:
        """The verdict word and why: saturation first (the data are not of the linear loop), then
        the clock (the test itself is unsuited), then the fit."""
        s = self.settings
        for record in ("estimation", "validation"):
            monitor = figures.get(f"saturation_{record}")
            if monitor and monitor["monitor_at_limit_pct"] > s.max_saturated_pct:
                return "saturated", (f"{monitor['monitor']} at its limit in {monitor['monitor_at_limit_pct']:g} % of "
                                     f"the {record} samples (over {s.max_saturated_pct:g} %): lower the amplitude")
        if s.fractional_clock:
            return "clock-mismatch", (f"the {s.clock_hz:g} Hz clock is not an integer fraction of the "
                                      f"{self.sample_hz:g} Hz sample rate ({self.hold:.3g} samples per bit)")
        clock = figures["clock"]
        if clock["verdict"] != "suitable":
            return "clock-mismatch", clock["reason"]
        fit = figures["fit_pct"]
        if fit is None or fit < s.min_fit_pct:
            return "poor-fit", (f"validation fit {'none' if fit is None else f'{fit:.1f}'} % is below "
                                f"{s.min_fit_pct:g} %")
        return "ok", f"validation fit {fit:.1f} % ≥ {s.min_fit_pct:g} %, clock suitable, not saturated"

    def output(self) -> Attachment | None:
        """The model as ``model.json`` (None before there is one)."""
        model = self.model()
        return None if model is None else Attachment("model.json", (json.dumps(model, indent=2) + "\n").encode(),
                                                     "application/json")

    def model(self) -> dict[str, Any] | None:
        """The identified model as plain JSON (the ``--save-model`` file), or None before it exists."""
        if self._outcome is None:
            return None
        s, m, figures = self.settings, self._outcome.model, self._outcome.figures
        return {
            "kind": "arx",
            "convention": "A(z^-1) y(t) = z^-nk B(z^-1) u(t), A = 1 + a1 z^-1 + ..., B = b0 + b1 z^-1 + ...; "
                          "u, y are deviations from u_mean, y_mean",
            "order": list(m.order), "a": m.a.tolist(), "b": m.b.tolist(),
            "sample_hz": self.sample_hz, "u_mean": figures["u_mean"], "y_mean": figures["y_mean"],
            "input": {"channel": self.dac.name, "unit": self.dac.unit},
            "output": {"channel": self.feedback.name, "unit": self.feedback.unit},
            "fit_pct": figures["fit_pct"], "fit_pct_estimation": figures["fit_pct_estimation"],
            "test": {"register": s.register, "clock_hz": s.clock_hz, "hold": self.hold, "amplitude": s.amplitude,
                     "offset": s.offset, "periods": s.periods, "settle_periods": s.settle_periods},
        }

    # --- analysis --------------------------------------------------------------------------
    def _saturation(self, monitor: np.ndarray) -> dict[str, Any]:
        name, limit = self.settings.saturation
        peak = float(np.max(np.abs(monitor)))
        # Within 1 % of the limit counts as at the limit: the reading is quantised and noisy.
        at_limit = float(np.mean(np.abs(monitor) >= 0.99 * limit) * 100.0)
        return {"monitor": name, "monitor_peak": round(peak, 3), "monitor_at_limit_pct": round(at_limit, 2),
                "saturated": at_limit > 0.0}

    def _analyse(self) -> _Outcome:
        s = self.settings
        est, val = self._records
        search = identify_arx(est.u, est.y, val.u, val.y, na_values=s.na_values, nk_values=s.nk_values,
                              nb_values=s.nb_values, criterion=s.criterion, period=self.period,
                              fs=self.sample_hz, max_hz=s.max_hz)
        na, nb, nk = _chosen(search, s.select, s.fit_margin)
        # The chosen structure alone, for its coefficients and frequency response.
        model = identify_arx(est.u, est.y, val.u, val.y, na_values=[na], nk_values=[nk], nb_values=[nb],
                             criterion=s.criterion, period=self.period, fs=self.sample_hz, max_hz=s.max_hz)
        u, y = est.u - est.u.mean(), est.y - est.y.mean()
        impulse = impulse_response(u, y, self.period, self.lags, skip=0)
        unit = np.zeros(self.lags)
        unit[0] = 1.0
        impulse_model = arx_simulate(model.a, model.b, model.order[2], unit)
        mismatch = 100.0 * np.linalg.norm(impulse - impulse_model) / max(np.linalg.norm(impulse_model), 1e-300)
        a, b = model.a, model.b
        den = 1.0 + a.sum()
        model_gain = np.maximum(np.abs(model.model_response), 1e-300)
        freq_error = np.abs(model.data_response - model.model_response) / model_gain
        correlation = self._correlation(u, y)
        # Groves judged the clock from the correlation (fig. 3.4), not from the fit.
        clock = judge_clock(impulse, correlation["correlation_tail_pct"], self.hold, s.clock_hz, s.max_hz)
        figures: dict[str, Any] = {
            **model.summary(),
            "selection": s.select,
            "candidates": search.summary()["candidates"],
            "dc_gain": float(b.sum() / den) if den != 0 else None,
            "sample_hz": self.sample_hz, "clock_hz": s.clock_hz, "hold": self.hold, "amplitude": s.amplitude,
            "advice": list(self.advice) + ([clock.reason] if clock.verdict != "suitable" else []),
            "clock": clock.summary(),
            "u_mean": float(est.u.mean()), "y_mean": float(est.y.mean()),
            "impulse_response": impulse.tolist(), "impulse_model": impulse_model.tolist(),
            "impulse_mismatch_pct": float(mismatch),
            **correlation,
            "frequency_response": {
                "hz": model.freqs_hz.tolist(),
                "data_gain": np.abs(model.data_response).tolist(),
                "data_phase_deg": np.degrees(np.angle(model.data_response)).tolist(),
                "model_gain": np.abs(model.model_response).tolist(),
                "model_phase_deg": np.degrees(np.angle(model.model_response)).tolist(),
            },
            "frequency_mismatch_pct": float(np.median(freq_error) * 100.0) if freq_error.size else None,
        }
        for record, label in ((est, "estimation"), (val, "validation")):
            if record.monitor is not None:
                figures[f"saturation_{label}"] = self._saturation(record.monitor)
        return _Outcome(model, figures)

    def _correlation(self, u: np.ndarray, y: np.ndarray) -> dict[str, Any]:
        """Groves's correlation curve ``R_uy(k) / R_uu(0)`` and how noisy it is.

        A maximal-length PRBS held a whole number of samples per bit has a flat input
        autocorrelation beyond one bit, so the curve is the impulse response smoothed over a
        bit and its tail, past the settling time, holds measurement noise only. Bits of
        varying length put sidelobes into the autocorrelation and the curve's tail.
        """
        r_uu, r_uy = xcorr(u, u), xcorr(u, y)
        curve = r_uy / r_uu[0]
        half = self.period // 2
        sidelobes = r_uu[math.ceil(self.hold) + 1 : half] / r_uu[0]
        tail = curve[self.lags : min(half, 5 * self.lags)]
        peak = float(np.max(np.abs(curve[: self.lags])))
        return {
            "correlation": curve[: self.lags].tolist(),
            "autocorrelation_sidelobe_pct": float(np.std(sidelobes) * 100.0) if sidelobes.size > 1 else 0.0,
            "correlation_tail_pct": float(np.std(tail) / peak * 100.0) if tail.size > 1 and peak > 0 else None,
        }

    def _model_message(self) -> dict[str, Any]:
        m = self._outcome.model
        return {"theta": np.concatenate((m.a, m.b)).tolist(), "order": list(m.order), "a": m.a.tolist(),
                "b": m.b.tolist(), "fit_pct": m.fit_pct, "loss": m.loss}


# --- bench run identify --------------------------------------------------------------------------

_DEFAULTS = IdentifySettings()
_PRBS = "PRBS test (Groves §3.3); the sample rate is the rig's, set with --interval"
_MODEL = "model (Groves §3.4)"


def monitor_spec(text: str) -> tuple[str, float] | str | None:
    """``NAME=LIMIT`` (a channel and the |value| at which it saturates), ``none`` or ``auto``."""
    if text.lower() in ("none", "auto"):
        return None if text.lower() == "none" else "auto"
    name, _, limit = text.partition("=")
    try:
        return name, float(limit)
    except ValueError:
        raise SettingError(f"expected CHANNEL=LIMIT, e.g. SERVOI=50, got {text!r}") from None


@dataclass
class IdentifyOptions(LoopOptions):
    """`bench run identify`."""

    method: str = setting("prbs", "prbs: this PRBS/ARX test; sine-sweep: the stepped-sine test, run as "
                          "`bench run sweep` with its options", choices=("prbs", "sine-sweep"))
    register: int = setting(_DEFAULTS.register, "shift-register stages, 2..11 except 8", group=_PRBS, min=2, max=11)
    clock: float | None = setting(None, "PRBS clock; the sample rate must be an integer multiple", unit="Hz",
                                  parse=number, default_text=f"{_DEFAULTS.clock_hz:g}", group=_PRBS,
                                  min=0.001, max=100_000)
    hold: float | None = setting(None, "samples per PRBS bit, instead of --clock (clock = sample rate / hold)",
                                 parse=number, group=_PRBS, min=1, max=100_000)
    amplitude: float = setting(_DEFAULTS.amplitude, "PRBS level, ± about the offset, units of the channel",
                               group=_PRBS, above=0, max=1e6)
    # ≥ 2: the data's frequency response (bench.control.identify_arx) drops the first kept period.
    periods: int = setting(_DEFAULTS.periods, "whole PRBS periods kept per record", min=2, group=_PRBS, max=100)
    settle_periods: int = setting(_DEFAULTS.settle_periods, "leading periods dropped while the response settles",
                                  min=1, group=_PRBS, max=100)
    fractional_clock: bool = setting(False, "allow a clock that does not divide the sample rate (Groves's "
                                     "noisy-correlation case)", group=_PRBS)
    monitor: Any = setting("auto", "channel watched for actuator saturation and its limit (auto: SERVOI=50 when "
                           "the rig has SERVOI, the mill's 50 mA valve; 'none' for no monitor)", parse=monitor_spec,
                           metavar="CHANNEL=LIMIT", group=_PRBS)
    na: list[int] = setting(list(_DEFAULTS.na_values), "A orders searched", parse=whole_list, metavar="N|N,M|N-M",
                            group=_MODEL, min=1, max=20)
    nb: list[int] | None = setting(None, "B lengths searched", parse=whole_list, metavar="N|N,M|N-M",
                                   default_text="nb = na, Groves's ARX(n, n)", group=_MODEL, min=1, max=20)
    nk: list[int] = setting(list(_DEFAULTS.nk_values), "delays searched, samples", parse=whole_list,
                            metavar="N|N,M|N-M", group=_MODEL, min=0, max=100)
    criterion: str = setting(_DEFAULTS.criterion, "information criterion ranking the structures",
                             choices=tuple(CRITERIA), group=_MODEL)
    select: str = setting(_DEFAULTS.select, "validation: fewest parameters within --fit-margin of the best "
                          "validation fit (Groves); criterion: the criterion's choice", choices=SELECTIONS,
                          group=_MODEL)
    fit_margin: float = setting(_DEFAULTS.fit_margin, "validation-fit margin of --select validation",
                                unit="percentage points", group=_MODEL, min=0, below=100)
    max_hz: float = setting(_DEFAULTS.max_hz, "top of the model/data frequency-response comparison", unit="Hz",
                            group=_MODEL, min=0.01, max=100_000)
    lags: int | None = setting(None, "impulse-response samples", parse=whole, min=1, default_text="0.2 s worth",
                               group=_MODEL, max=100_000)
    min_fit: float = setting(_DEFAULTS.min_fit_pct, "cross-validation fit below which the verdict is poor-fit",
                             unit="%", group=_MODEL, min=0, max=100)
    max_saturated: float = setting(_DEFAULTS.max_saturated_pct, "share of a record's samples with the monitor at "
                                   "its limit above which the verdict is saturated", unit="%", min=0, max=100,
                                   group=_PRBS)


def build(options: IdentifyOptions, run: RunSettings, rig: RigSession) -> Identify:
    """The PRBS test on the ``channel`` loop at the rig's sample rate."""
    index, dac, feedback, _ = loop_axis(options.channel, rig)
    sample_hz = 1.0 / rig.iface.interval_s
    if options.hold is not None:
        clock = clock_from_hold(options.hold, sample_hz)
        if options.clock is not None and not math.isclose(options.clock, clock, rel_tol=1e-9):
            raise BadValue("--clock with --hold", (options.clock, options.hold),
                           f"a clock of sample rate / hold = {clock:g} Hz, or only one of the two")
    else:
        clock = IdentifySettings.clock_hz if options.clock is None else options.clock
    scanned = list(rig.iface.channels)
    monitor = options.monitor
    if monitor == "auto":
        monitor = ("SERVOI", 50.0) if any(c is not None and c.name == "SERVOI" for c in scanned) else None
    settings = IdentifySettings(
        register=options.register, clock_hz=clock, amplitude=options.amplitude, periods=options.periods,
        settle_periods=options.settle_periods, offset=options.offset, na_values=tuple(options.na),
        nk_values=tuple(options.nk), nb_values=None if options.nb is None else tuple(options.nb),
        criterion=options.criterion, select=options.select, fit_margin=options.fit_margin, max_hz=options.max_hz,
        lags=options.lags, min_fit_pct=options.min_fit, fractional_clock=options.fractional_clock,
        saturation=monitor, max_saturated_pct=options.max_saturated)
    return Identify(settings, dac, feedback, sample_hz, scanned, hold_codes(rig), index)


VERDICTS = (
    Verdict("ok", True, "validation fit ≥ --min-fit, the clock judged suitable from the correlation, and the "
            "monitor at its limit in no more than --max-saturated of either record's samples"),
    Verdict("saturated", False, "the monitor (the valve current) at its limit in more than --max-saturated of a "
            "record's samples: the data are not of the linear loop"),
    Verdict("clock-mismatch", False, "the clock does not divide the sample rate (--fractional-clock), or the "
            "correlation judges it too slow or too fast for the loop (result 'clock')"),
    Verdict("poor-fit", False, "validation (cross-validation) fit below --min-fit"),
)

SPEC = ProcedureSpec("identify", "PRBS test and ARX identification of a rig loop", "Groves ch. 3",
                     IdentifyOptions, build, plays_motion=False, saves="save_model", verdicts=VERDICTS,
                     figures=(Figure("order", "ARX order [na, nb, nk]"), Figure("fit_pct", "validation fit", "%"),
                              Figure("fit_pct_estimation", "estimation fit", "%"), Figure("dc_gain", "DC gain"),
                              Figure("saturated_pct", "monitor at its limit (worst record)", "% of samples"),
                              Figure("amplitude", "PRBS amplitude"), Figure("clock_hz", "PRBS clock", "Hz")))
