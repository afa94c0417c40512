"""The pole-placement self-tuning controller, one sample at a time (Groves §4, App. B8).

Each tick the controller receives the reference r(t) and the measured output y(t) and returns
the control u(t); it does no I/O and keeps no clock, so a procedure calls :meth:`SelfTuner.step`
from its per-tick hook and logs the :class:`Tick` it gets back.

Per tick: the RLS estimator takes the new sample (regressor built from the inputs as applied:
an ``actuator`` such as a DAC that rounds to its code tells the tuner what it made of u);
until switch-on the control is the reference itself (open loop, Groves fig. 4.2); after
switch-on the estimate goes through Kučera's algorithm and pole-placement synthesis and the
control law ``F u = H r − G y`` runs. Around the estimator sits Groves's "jacketing" (§3.4, §5.2):

- switch-on after ``settle_samples`` or as soon as the estimate has converged;
- convergence = relative change of θ over ``converge_window`` samples below ``converge_tol``;
  the estimator is then frozen if ``freeze_when_converged``, and the performance monitor starts;
- the monitor keeps the normal equations of the prediction error on the regressor, weighted
  over ``monitor_window`` samples, and asks how much of the prediction-error energy a re-fit of
  θ to those samples would remove (the R² of the error on φ). Noise and disturbances a change
  of θ cannot explain do not count, however large, and neither do the square wave's transients
  as long as the model predicts them; a changed plant makes most of the error explainable.
  Above ``restart_share`` (and an RMS error above ``error_floor``) performance has degraded:
  the estimator is unfrozen and its covariance scaled up by ``restart_inflation``, so it
  re-learns from the estimate it had instead of from nothing, and converges and freezes again;
- an estimate that goes non-finite or beyond ``theta_limit`` is discarded: the last good
  estimate is restored with a fresh covariance;
- a jump in y larger than ``jump_threshold`` resets the covariance (Groves's ``P RESET``);
- u is clipped to ``[u_min, u_max]`` and its change per sample to ``du_max``, each
  occurrence reported.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.errors import BadValue

from . import _checks
from .kucera import kucera
from .poleplace import DEFAULT_MAX_CONDITION, Synthesis, closed_loop_poles, desired_poles, synthesise
from .rls import RLS, ArxRegressor


class Event(enum.Enum):
    """Things that happened in a tick, for the run log."""

    SWITCH_ON = "switch_on"
    CONVERGED = "converged"
    FREEZE = "freeze"
    RESTART = "restart"
    DISCARD = "discard"
    JUMP_RESET = "jump_reset"
    SYNTHESIS_FAILED = "synthesis_failed"
    LIMIT = "limit"
    RATE = "rate"


@dataclass(frozen=True)
class SelfTunerConfig:
    """Settings of a :class:`SelfTuner`; units are those of u and y unless stated."""

    na: int = 5
    """A coefficients estimated."""
    nb: int = 5
    """B coefficients estimated."""
    nk: int = 1
    """Input delay (samples, ≥ 1)."""
    fs: float = 200.0
    """Sample rate (Hz)."""
    wn: float = 200.0
    """Desired natural frequency (rad/s)."""
    zeta: float = 0.7
    """Desired damping ratio."""
    lam: float = 1.0
    """RLS forgetting factor."""
    p0: float = 1e4
    """Initial and reset covariance."""
    ud: bool = True
    """UD-factorised estimator."""
    trace_max: float | None = None
    """Covariance trace bound (anti wind-up with forgetting)."""
    kucera_tol: float | None = 1e-4
    """Kučera tolerance; ``None`` skips the common-factor removal."""
    max_condition: float = DEFAULT_MAX_CONDITION
    """Synthesis problems worse conditioned than this keep the previous controller."""
    settle_samples: int | None = 100
    """Switch on at this sample count (Groves: 100 samples = 0.5 s); ``None`` = only on convergence."""
    converge_window: int = 20
    """Samples over which the change of θ is judged."""
    converge_tol: float | None = None
    """Relative change of θ over the window that counts as converged; ``None`` disables."""
    freeze_when_converged: bool = True
    """Stop updating the estimate once converged (until degraded performance restarts it)."""
    monitor_window: int = 200
    """Samples (time constant) over which the performance monitor weighs the prediction error."""
    restart_share: float = 0.3
    """Share of the prediction-error energy a re-fit of θ would remove that counts as degraded."""
    restart_inflation: float | None = 100.0
    """A restart multiplies the covariance by this; ``None`` resets it to ``p0·I`` instead."""
    error_floor: float = 0.0
    """RMS prediction error that never counts as degraded (the measurement noise level)."""
    theta_limit: float = 1e6
    """‖θ‖ above this is a diverging estimate."""
    jump_threshold: float | None = None
    """|y(t) − y(t−1)| above this resets the covariance; ``None`` disables."""
    u_min: float = -math.inf
    """Lowest control value."""
    u_max: float = math.inf
    """Highest control value."""
    du_max: float | None = None
    """Largest control change per sample; ``None`` disables."""

    def __post_init__(self) -> None:
        _checks.count("na", self.na, minimum=1)
        _checks.count("nb", self.nb, minimum=1)
        _checks.count("nk", self.nk, minimum=1)
        _checks.count("converge_window", self.converge_window, minimum=1)
        _checks.count("monitor_window", self.monitor_window, minimum=2)
        if self.settle_samples is not None:
            _checks.count("settle_samples", self.settle_samples, minimum=0)
        if self.settle_samples is None and self.converge_tol is None:
            raise BadValue("switch-on rule", "neither settle_samples nor converge_tol", "at least one of them")
        for name in ("fs", "wn", "zeta", "p0", "theta_limit", "max_condition"):
            _checks.positive(name, getattr(self, name))
        if not _checks.positive("restart_share", self.restart_share) < 1:
            raise BadValue("restart_share", self.restart_share, "a share between 0 and 1")
        for name in ("converge_tol", "jump_threshold", "du_max", "trace_max", "kucera_tol"):
            if getattr(self, name) is not None:
                _checks.positive(name, getattr(self, name))
        inflation = self.restart_inflation
        if inflation is not None and not _checks.positive("restart_inflation", inflation) >= 1:
            raise BadValue("restart_inflation", inflation, "≥ 1 (or None: reset to p0·I)")
        if not self.error_floor >= 0:
            raise BadValue("error_floor", self.error_floor, "≥ 0")
        if not self.u_min < self.u_max:
            raise BadValue("control limits", (self.u_min, self.u_max), "u_min < u_max")


@dataclass(frozen=True)
class Restart:
    """A restart of the estimator on degraded performance: when, and what the monitor saw."""

    tick: int
    """Sample index of the restart."""
    explained_share: float
    """Share of the prediction-error energy a re-fit of θ would have removed (above ``restart_share``)."""
    rms_error: float
    """Weighted RMS prediction error of the frozen estimate over the monitor window (units of y)."""


@dataclass(frozen=True)
class Tick:
    """What one :meth:`SelfTuner.step` did."""

    tick: int
    """Sample index, 0 for the first sample."""
    u: float
    """Control applied at this tick (after limits, as the actuator applied it)."""
    closed_loop: bool
    """The pole-placement law produced u (False: u = r, open loop)."""
    frozen: bool
    """The estimator is frozen."""
    theta: np.ndarray
    """Estimate ``[a1..a_na, b0..b_{nb−1}]`` after this tick."""
    p_trace: float
    """Trace of the estimator covariance."""
    prediction_error: float
    """``y(t) − φ(t)ᵀθ(t−1)``, before the estimate moved."""
    controller: Synthesis | None
    """The controller in use (``None`` before switch-on)."""
    events: tuple[Event, ...]
    """What happened, in order."""
    degradation: float | None = None
    """The monitor's share of prediction-error energy a re-fit would remove (``None``: not monitoring)."""

    def as_record(self) -> dict:
        """The tick as plain JSON types, e.g. for the ``/bench/model`` log topic."""
        controller = self.controller
        return {
            "tick": self.tick,
            "u": self.u,
            "closed_loop": self.closed_loop,
            "frozen": self.frozen,
            "theta": self.theta.tolist(),
            "p_trace": self.p_trace,
            "prediction_error": self.prediction_error,
            "f": None if controller is None else controller.f.tolist(),
            "g": None if controller is None else controller.g.tolist(),
            "h": None if controller is None else controller.h.tolist(),
            "condition": None if controller is None else controller.condition,
            "events": [event.value for event in self.events],
            "degradation": self.degradation,
        }


class PerformanceMonitor:
    """How much of the recent prediction error a different θ would have removed (Groves's "monitor
    the performance of the estimator", §5.2).

    Keeps ``R = Σ w φφᵀ``, ``s = Σ w φ e`` and ``E = Σ w e²`` with exponential weights of time
    constant ``window`` samples, e being the prediction error of the estimate in use. A re-fit
    of θ to those samples would move it by ``R⁻¹ s`` and lower the error energy by ``sᵀR⁻¹s``;
    its share of E is the R² of e on φ, between 0 and 1. For a right model it is the share of
    noise that n regressors fit by chance (about ``n / (2·window)`` for white noise), whatever
    the noise level; for a changed plant most of the error is explainable and it nears 1.

    Args:
        n: number of parameters (length of φ).
        window: time constant of the weights, samples (≥ 2); the share is only judged (`ready`)
            once that many samples are in.
    """

    def __init__(self, n: int, window: int) -> None:
        self.window = _checks.count("monitor window", window, minimum=2)
        self._forget = 1.0 - 1.0 / self.window
        self._R = np.zeros((n, n))
        self._s = np.zeros(n)
        self._energy = 0.0
        self._weight = 0.0
        self.samples = 0
        """Samples taken since the monitor started."""

    def add(self, phi: np.ndarray, error: float) -> None:
        """Take the regressor φ(t) and the prediction error ``y(t) − φ(t)ᵀθ`` of the estimate in use."""
        lam = self._forget
        self._R *= lam
        self._R += np.outer(phi, phi)
        self._s *= lam
        self._s += error * phi
        self._energy = lam * self._energy + error * error
        self._weight = lam * self._weight + 1.0
        self.samples += 1

    @property
    def ready(self) -> bool:
        """A window's worth of samples is in."""
        return self.samples >= self.window

    @property
    def rms_error(self) -> float:
        """Weighted RMS prediction error (units of y)."""
        return math.sqrt(self._energy / self._weight) if self._weight else 0.0

    def explained_share(self) -> float:
        """``sᵀR⁻¹s / E``: the share of the weighted error energy a re-fit of θ would remove (0..1)."""
        if self._energy <= 0.0:
            return 0.0
        # Least squares rather than a solve: with a poorly exciting input R is near singular, and
        # the share is the projection of e on what φ spans, which lstsq computes without blowing up.
        step = np.linalg.lstsq(self._R, self._s, rcond=1e-10)[0]
        return min(1.0, max(0.0, float(self._s @ step) / self._energy))


class SelfTuner:
    """Pole-placement self-tuning controller; feed it one sample per tick.

    Args:
        config: the settings; defaults are Groves's (ARX(5,5), ωn = 200 rad/s, ζ = 0.7, 200 Hz).
        actuator: what the actuator applies when asked for u (units of u), e.g. the value of the
            nearest DAC code; ``None`` when it applies u as asked.
    """

    def __init__(self, config: SelfTunerConfig | None = None,
                 actuator: Callable[[float], float] | None = None) -> None:
        self.config = config = config or SelfTunerConfig()
        self.actuator = actuator
        """What the actuator makes of a wanted u (e.g. the value of the nearest DAC code); ``None``:
        applied as asked. The tuner regresses on, and the control law remembers, the applied value."""
        self.t_poly = desired_poles(config.wn, config.zeta, config.fs)
        """Desired closed-loop polynomial T (no leading 1)."""
        self.rls = RLS(config.na + config.nb, config.lam, config.p0, config.ud, config.trace_max)
        """The estimator (θ = [a; b])."""
        self._regressor = ArxRegressor(config.na, config.nb, config.nk)
        self.controller: Synthesis | None = None
        """The controller in use."""
        self.closed_loop = False
        """The control law is on."""
        self.frozen = False
        """The estimator is frozen."""
        self.ticks = 0
        """Samples taken."""
        self.switch_on_tick: int | None = None
        """Tick at which the controller first switched on."""
        self.design_order: tuple[int, int] | None = None
        """(na, nb) of the model the controller in use was designed on: less than the estimate's
        when Kučera's algorithm removed a near-common factor."""
        self.monitor: PerformanceMonitor | None = None
        """The performance monitor, from convergence until a restart (``None`` otherwise)."""
        self._degradation: float | None = None
        self.restarts: list[Restart] = []
        """Every restart on degraded performance, in order."""
        self._theta_history: list[np.ndarray] = []
        # Control-law histories, newest first; long enough for the full-order controller.
        self._r = np.zeros(1)
        self._y = np.zeros(config.na)
        self._u = np.zeros(config.nb + config.nk - 1)

    @property
    def a(self) -> np.ndarray:
        """Estimated A coefficients a1..a_na."""
        return self.rls.theta[: self.config.na].copy()

    @property
    def b(self) -> np.ndarray:
        """Estimated B coefficients b0..b_{nb−1} (at delay nk)."""
        return self.rls.theta[self.config.na :].copy()

    def closed_loop_poles(self) -> np.ndarray:
        """Poles of the current estimate with the controller in use (z-plane), dominant first.

        Raises:
            BadValue: before the controller has been designed.
        """
        if self.controller is None:
            raise BadValue("controller", None, "a designed controller (after switch-on)")
        b = np.concatenate((np.zeros(self.config.nk - 1), self.b))
        poles = closed_loop_poles(self.a, b, self.controller.f, self.controller.g)
        return poles[np.argsort(-np.abs(poles), kind="stable")]

    def step(self, r: float, y: float) -> Tick:
        """Take reference r(t) and measurement y(t); return the control u(t) and what happened.

        Raises:
            BadValue: a non-finite r or y.
        """
        if not (math.isfinite(r) and math.isfinite(y)):
            raise BadValue("self-tuner sample", (r, y), "finite r and y")
        cfg, events = self.config, []
        if cfg.jump_threshold is not None and self.ticks and abs(y - self._y[0]) > cfg.jump_threshold:
            self.rls.reset_covariance()
            events.append(Event.JUMP_RESET)
        phi = self._regressor.phi()
        error = float(y - phi @ self.rls.theta)
        if self.monitor is not None:
            self.monitor.add(phi, error)
        estimating = not self.frozen
        if estimating:
            self._estimate(phi, y, events)
        was_closed_loop = self.closed_loop
        self._supervise(events)
        # Redesign whenever the estimate moved, the tick that freezes it included: the frozen
        # controller is then the design of the frozen estimate.
        if was_closed_loop and estimating:
            self._design(events)
        u = self._control(r, y, events)
        self._regressor.push(u, y)
        self._push_history(r, y, u)
        self.ticks += 1
        return Tick(tick=self.ticks - 1, u=u, closed_loop=self.closed_loop, frozen=self.frozen, theta=self.rls.theta.copy(),
                    p_trace=self.rls.trace, prediction_error=error, controller=self.controller,
                    events=tuple(events), degradation=self._degradation)

    def _estimate(self, phi: np.ndarray, y: float, events: list[Event]) -> None:
        last_good = self.rls.copy()
        theta = self.rls.update(phi, y)
        if not (np.all(np.isfinite(theta)) and np.isfinite(self.rls.trace)
                and np.linalg.norm(theta) <= self.config.theta_limit):
            self.rls = last_good
            self.rls.reset_covariance()
            self._theta_history.clear()
            events.append(Event.DISCARD)
            return
        self._theta_history.append(theta.copy())
        if len(self._theta_history) > self.config.converge_window + 1:
            del self._theta_history[0]

    def _converged(self) -> bool:
        cfg = self.config
        if cfg.converge_tol is None or len(self._theta_history) <= cfg.converge_window:
            return False
        newest, oldest = self._theta_history[-1], self._theta_history[0]
        scale = np.linalg.norm(newest)
        return scale > 0 and np.linalg.norm(newest - oldest) <= cfg.converge_tol * scale

    def _supervise(self, events: list[Event]) -> None:
        cfg = self.config
        self._degradation = None
        if self.monitor is None and self._converged():
            self.monitor = PerformanceMonitor(cfg.na + cfg.nb, cfg.monitor_window)
            events.append(Event.CONVERGED)
            if cfg.freeze_when_converged and self.closed_loop:
                self.frozen = True
                events.append(Event.FREEZE)
        elif self.monitor is not None and self.monitor.ready:
            self._degradation = share = self.monitor.explained_share()
            if share > cfg.restart_share and self.monitor.rms_error > cfg.error_floor:
                self.restarts.append(Restart(self.ticks, share, self.monitor.rms_error))
                self.frozen = False
                self.monitor = None
                self._theta_history.clear()
                if cfg.restart_inflation is None:
                    self.rls.reset_covariance()
                else:
                    self.rls.scale_covariance(cfg.restart_inflation)
                events.append(Event.RESTART)
        if not self.closed_loop:
            due = cfg.settle_samples is not None and self.ticks + 1 >= cfg.settle_samples
            if due or self.monitor is not None:
                self._design(events)
                if self.controller is not None:
                    self.closed_loop = True
                    self.switch_on_tick = self.ticks
                    events.append(Event.SWITCH_ON)
                    if cfg.freeze_when_converged and self.monitor is not None:
                        self.frozen = True
                        events.append(Event.FREEZE)

    def _design(self, events: list[Event]) -> None:
        cfg = self.config
        a, b = self.a, self.b
        if cfg.kucera_tol is not None:
            try:
                a, b = kucera(a, b, cfg.kucera_tol)
            except BadValue:
                events.append(Event.SYNTHESIS_FAILED)
                return
        # The synthesis assumes one sample of delay; extra delay becomes leading zeros of B.
        b = np.concatenate((np.zeros(cfg.nk - 1), b))
        try:
            self.controller = synthesise(a, b, self.t_poly, max_condition=cfg.max_condition)
        except BadValue:
            events.append(Event.SYNTHESIS_FAILED)
            return
        self.design_order = (a.size, b.size - (cfg.nk - 1))

    def _control(self, r: float, y: float, events: list[Event]) -> float:
        cfg = self.config
        if self.closed_loop and self.controller is not None:
            f, g, h = self.controller.f, self.controller.g, self.controller.h
            # F u(t) = H r(t) − G y(t); G and H start at lag 0 (y(t), r(t)), F after its 1.
            y_lags = np.concatenate(([y], self._y))
            r_lags = np.concatenate(([r], self._r))
            u = float(h @ r_lags[: h.size] - g @ y_lags[: g.size] - f @ self._u[: f.size])
        else:
            u = float(r)
        limited = min(max(u, cfg.u_min), cfg.u_max)
        if limited != u:
            events.append(Event.LIMIT)
        previous = self._u[0]
        if cfg.du_max is not None and self.ticks and abs(limited - previous) > cfg.du_max:
            limited = previous + math.copysign(cfg.du_max, limited - previous)
            events.append(Event.RATE)
        return limited if self.actuator is None else float(self.actuator(limited))

    def _push_history(self, r: float, y: float, u: float) -> None:
        for history, value in ((self._r, r), (self._y, y), (self._u, u)):
            if history.size:
                history[1:] = history[:-1]
                history[0] = value
