"""Recursive least squares, plain and UD-factorised, with forgetting, reset and trace bounding (Groves App. B4/B5/C2).

``RLS`` estimates θ in ``y(t) = φ(t)ᵀ θ + e(t)`` one sample at a time. The plain form keeps the
covariance P itself; the UD form keeps ``P = U D Uᵀ`` (U unit upper triangular, D diagonal) and
updates the factors with Bierman's algorithm, which keeps P symmetric and positive definite
however long it runs — Groves's answer to the round-off build-up he met in the plain form.
Both forms give the same θ and P up to rounding, which the tests check.

Forgetting (λ < 1) lets the estimate follow a changing plant but winds P up when the input
stops exciting; ``trace_max`` bounds the trace against that wind-up. ``reset_covariance`` is
the covariance reset after a jump (Groves's ``P RESET``); ``scale_covariance`` the gentler
restart that keeps what the estimator has learnt, only with less confidence in it.

``ArxRegressor`` builds φ for ARX and extended-least-squares (ARMAX) models from a stream of
samples, so a caller feeds ``(u, y)`` and never indexes histories.
"""

from __future__ import annotations

import numpy as np

from drivers.errors import BadValue

from . import _checks


class RLS:
    """Recursive least-squares estimator of ``n`` parameters.

    Args:
        n: number of parameters.
        lam: forgetting factor, 0 < λ ≤ 1 (1 = no forgetting).
        p0: initial covariance ``P = p0·I`` (large = little confidence in θ = 0).
        ud: keep P as UD factors updated by Bierman's algorithm.
        trace_max: when set, P is scaled down whenever its trace exceeds this bound.
    """

    def __init__(self, n: int, lam: float = 1.0, p0: float = 1e4, ud: bool = False,
                 trace_max: float | None = None) -> None:
        self.n = _checks.count("RLS parameter count", n, minimum=1)
        lam = _checks.positive("forgetting factor", lam)
        if lam > 1:
            raise BadValue("forgetting factor", lam, "0 < λ ≤ 1")
        self.lam = lam
        self.p0 = _checks.positive("initial covariance p0", p0)
        if trace_max is not None:
            trace_max = _checks.positive("trace bound", trace_max)
        self.trace_max = trace_max
        self.ud = bool(ud)
        self.theta = np.zeros(self.n)
        """Current estimate θ."""
        self.error = 0.0
        """Prediction error ``y − φᵀθ`` of the last update, before θ moved."""
        self._P = np.empty((0, 0))
        self._U = np.empty((0, 0))
        self._D = np.empty(0)
        self.reset_covariance()

    @property
    def P(self) -> np.ndarray:
        """Covariance matrix (reconstructed as ``U D Uᵀ`` in the UD form)."""
        if self.ud:
            return (self._U * self._D) @ self._U.T
        return self._P.copy()

    @property
    def trace(self) -> float:
        """Trace of P, the usual single figure of how unsure the estimate is."""
        if self.ud:
            return float(np.einsum("ij,ij,j->", self._U, self._U, self._D))
        return float(np.trace(self._P))

    def reset_covariance(self, p0: float | None = None) -> None:
        """Set ``P = p0·I`` and keep θ, so the estimator re-learns quickly after a jump.

        Args:
            p0: new initial covariance; the constructor's ``p0`` when omitted.
        """
        p0 = self.p0 if p0 is None else _checks.positive("reset covariance p0", p0)
        if self.ud:
            self._U = np.eye(self.n)
            self._D = np.full(self.n, p0)
        else:
            self._P = p0 * np.eye(self.n)

    def scale_covariance(self, factor: float) -> None:
        """Multiply P by ``factor`` and keep θ: ``factor`` > 1 weighs all past samples ``1/factor``.

        Unlike :meth:`reset_covariance` this keeps the shape of P, so directions the data
        never excited stay as uncertain as they were relative to the others.

        Raises:
            BadValue: a factor that is not positive and finite.
        """
        factor = _checks.positive("covariance scale factor", factor)
        if self.ud:
            self._D *= factor
        else:
            self._P *= factor

    def restart(self) -> None:
        """Forget everything: θ = 0 and P = p0·I."""
        self.theta = np.zeros(self.n)
        self.error = 0.0
        self.reset_covariance()

    def copy(self) -> "RLS":
        """An independent copy (to keep a last good estimate to fall back on)."""
        other = RLS.__new__(RLS)
        other.__dict__.update(self.__dict__)
        other.theta = self.theta.copy()
        other._P, other._U, other._D = self._P.copy(), self._U.copy(), self._D.copy()
        return other

    def update(self, phi: np.ndarray, y: float) -> np.ndarray:
        """Take one sample.

        Args:
            phi: regressor φ(t), length n.
            y: measured output y(t).

        Returns:
            the updated θ (the estimator's own array; copy it to keep a history).

        Raises:
            BadValue: a regressor of the wrong length or a non-finite sample.
        """
        phi = np.asarray(phi, dtype=float)
        if phi.shape != (self.n,):
            raise BadValue("regressor φ shape", phi.shape, f"({self.n},)")
        if not (np.all(np.isfinite(phi)) and np.isfinite(y)):
            raise BadValue("RLS sample", "non-finite φ or y", "finite numbers")
        self.error = float(y - phi @ self.theta)
        gain = self._update_ud(phi) if self.ud else self._update_plain(phi)
        self.theta = self.theta + gain * self.error
        if self.trace_max is not None:
            trace = self.trace
            if trace > self.trace_max:
                self.scale_covariance(self.trace_max / trace)
        return self.theta

    def _update_plain(self, phi: np.ndarray) -> np.ndarray:
        p_phi = self._P @ phi
        gain = p_phi / (self.lam + phi @ p_phi)
        P = (self._P - np.outer(gain, p_phi)) / self.lam
        # Re-symmetrise: the subtraction loses symmetry to rounding, and an asymmetric P is
        # the start of the divergence the UD form exists to avoid.
        self._P = 0.5 * (P + P.T)
        return gain

    def _update_ud(self, phi: np.ndarray) -> np.ndarray:
        # Bierman's rank-one update of P = U D Uᵀ with forgetting (Groves App. B5, after
        # Ljung & Söderström): column j of U only needs columns < j, so one pass suffices.
        U, D, lam = self._U, self._D, self.lam
        f = U.T @ phi
        g = D * f
        v = np.zeros(self.n)
        beta = lam
        for j in range(self.n):
            beta_prev = beta
            beta = beta_prev + f[j] * g[j]
            D[j] *= beta_prev / (beta * lam)
            mu = -f[j] / beta_prev
            v[j] = g[j]
            if j:
                column = U[:j, j].copy()
                U[:j, j] = column + v[:j] * mu
                v[:j] += column * g[j]
        return v / beta


class ArxRegressor:
    """Builds φ(t) for ``A y = B u(t − nk) + C e`` from a stream of samples.

    ``φ(t) = [−y(t−1) … −y(t−na), u(t−nk) … u(t−nk−nb+1), ε(t−1) … ε(t−nc)]``; with ``nc > 0``
    this is extended least squares, ε being the a-posteriori residual the caller reports
    back through :meth:`push`. θ is then ``[a1..a_na, b0..b_{nb−1}, c1..c_nc]``.

    Args:
        na: number of a coefficients.
        nb: number of b coefficients.
        nk: input delay in samples, ≥ 0.
        nc: number of c coefficients (0 = plain ARX).
    """

    def __init__(self, na: int, nb: int, nk: int = 1, nc: int = 0) -> None:
        self.na = _checks.count("na", na)
        self.nb = _checks.count("nb", nb)
        self.nk = _checks.count("nk", nk)
        self.nc = _checks.count("nc", nc)
        if self.na + self.nb + self.nc == 0:
            raise BadValue("model orders", (na, nb, nc), "at least one parameter")
        self._y = np.zeros(self.na)
        # u(t−1), u(t−2), … back to u(t − nk − nb + 1); u(t) itself arrives with phi() when nk = 0.
        self._u = np.zeros(max(self.nk + self.nb - 1, 0))
        self._e = np.zeros(self.nc)

    @property
    def n(self) -> int:
        """Length of φ."""
        return self.na + self.nb + self.nc

    def phi(self, u_now: float = 0.0) -> np.ndarray:
        """φ(t) from the history pushed so far; ``u_now`` is u(t), used only when nk = 0."""
        u_back = np.concatenate(([u_now], self._u))  # u_back[i] = u(t − i)
        return np.concatenate((-self._y, u_back[self.nk : self.nk + self.nb], self._e))

    def push(self, u: float, y: float, residual: float = 0.0) -> None:
        """Record the sample of time t so the next φ is φ(t+1).

        Args:
            u: u(t) as applied.
            y: y(t) as measured.
            residual: ε(t) = y(t) − φ(t)ᵀθ(t) (a-posteriori), used when nc > 0.
        """
        if self.na:
            self._y[1:] = self._y[:-1]
            self._y[0] = y
        if self._u.size:
            self._u[1:] = self._u[:-1]
            self._u[0] = u
        if self.nc:
            self._e[1:] = self._e[:-1]
            self._e[0] = residual
