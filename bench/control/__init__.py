"""System identification and pole-placement self-tuning control (SPEC §7.3, §13; Groves ch. 3–4).

Pure algorithms on numpy arrays, no I/O. Polynomials follow Groves's MATLAB convention: a
monic polynomial is stored without its leading 1 (``a = [a1..an]`` for ``A = 1 + a1 z⁻¹ + …``).

Stable names (SPEC §13): :func:`prbs`, :func:`xcorr`, :class:`RLS`, :func:`arx_fit`,
:func:`kucera`, :func:`pole_placement`, :func:`desired_poles`.
"""

from .arx import (arx_fit, arx_predict, arx_regressors, arx_simulate, empirical_frequency_response, fit_percent,
                  frequency_response)
from .correlation import ClockJudgement, impulse_response, judge_clock, significant_length, whole_periods, xcorr
from .freqresp import (FactoredTF, SinePoint, SineStep, TfFit, fit_transfer_function, natural_frequency_hz,
                       sine_response, sine_wave, stepped_sine)
from .identification import (ArxIdentification, Candidate, identify_arx, information_criterion, loss_function,
                             select_order, simulated_fit)
from .kucera import kucera
from .mracs import (Mracs, MracsSettings, compensator, follower_gains, lyapunov_p, reference_model,
                    second_order_plant)
from .poleplace import (Synthesis, closed_loop_polynomial, closed_loop_poles, desired_poles, pole_placement,
                        synthesise)
from .prbs import FEEDBACK_TAP, PrbsTest, prbs, prbs_sampled
from .references import Reference, reference_waveform
from .response import StepFigures, step_figures
from .rls import RLS, ArxRegressor
from .selftuner import Event, PerformanceMonitor, Restart, SelfTuner, SelfTunerConfig, Tick

__all__ = [
    "ClockJudgement", "FactoredTF", "Mracs", "MracsSettings", "SinePoint", "SineStep", "TfFit", "compensator", "fit_transfer_function",
    "follower_gains", "lyapunov_p", "natural_frequency_hz", "reference_model", "second_order_plant",
    "sine_response", "sine_wave", "stepped_sine",
    "FEEDBACK_TAP", "RLS", "ArxIdentification", "ArxRegressor", "Candidate", "Event", "PerformanceMonitor", "PrbsTest",
    "Reference", "Restart",
    "SelfTuner", "SelfTunerConfig", "StepFigures", "Synthesis", "Tick", "arx_fit", "arx_predict", "arx_regressors", "arx_simulate",
    "closed_loop_poles", "closed_loop_polynomial", "desired_poles", "empirical_frequency_response",
    "fit_percent", "frequency_response", "identify_arx", "impulse_response", "information_criterion", "judge_clock",
    "kucera", "loss_function", "pole_placement", "prbs", "prbs_sampled", "reference_waveform", "select_order",
    "significant_length", "simulated_fit", "step_figures", "synthesise", "whole_periods", "xcorr",
]
