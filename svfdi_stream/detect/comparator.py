"""Compare each window's feature with the nominal signature: statistics, thresholds, alarm states.

Symbols: x (d,) a window's feature, μ (d,) the nominal mean, P = Σ⁻¹ (d × d) the nominal precision (shrunk
covariance inverted), J (d × q) the fault directions ∂x/∂θ per unit relative drift, one column per
parameter. With the whitened deviation e = Σ^(-1/2)(x - μ) and directions J̃ = Σ^(-1/2) J:

- :class:`Omnibus`: T² = (x - μ)ᵀ P (x - μ), the Hotelling / χ² statistic; sees changes nobody labelled.
- :class:`DirectionalGLR`: per parameter j the generalised likelihood ratio of a drift along J_j,
  g_j = (J̃_jᵀ e)² / ‖J̃_j‖², maximised over j; the drift estimate is J̃_jᵀ e / ‖J̃_j‖².
- :class:`Cusum`: S_t = max(0, S_(t-1) + u_t - k) over windows of a standardised statistic u_t, for slow
  drifts; its last reset is the onset estimate.
- :class:`DirectionalCusum`: a two-sided CUSUM per fault direction on the standardised projections
  z_j = J̃_jᵀ e / ‖J̃_j‖; accumulates a small persistent drift along a known direction.

Every statistic has ``update(x) -> (n,)`` on a batch of windows (rows). Thresholding is a wrapper around
any of them (:class:`Thresholded`), and :class:`AlarmState` turns the exceed/not-exceed sequence into
raise and clear events with hysteresis and a minimum duration.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from svfdi_stream.errors import ConfigError

__all__ = ["Omnibus", "quadratic_form", "DirectionalGLR", "Cusum", "DirectionalCusum", "Thresholded", "AlarmState", "Transition"]


def _rows(x: np.ndarray, d: int) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != d:
        raise ConfigError(f"expected features of dimension {d}, got shape {np.shape(x)}", field="feature")
    return arr


class Omnibus:
    """T² = (x - μ)ᵀ P (x - μ) per window."""

    def __init__(self, *, mean: np.ndarray, precision: np.ndarray) -> None:
        self.mean = np.asarray(mean, float)
        self.precision = np.asarray(precision, float)
        d = self.mean.shape[0]
        if self.precision.shape != (d, d):
            raise ConfigError(f"precision must be {d} x {d}, got {self.precision.shape}", field="precision")

    def update(self, x: np.ndarray) -> np.ndarray:
        return quadratic_form(_rows(x, self.mean.shape[0]) - self.mean, self.precision)


def quadratic_form(E: np.ndarray, P: np.ndarray) -> np.ndarray:
    """eᵢᵀ P eᵢ of every row of E (n, d) through one matrix product: the T² of live windows (``Omnibus``)
    and of the windows a signature is calibrated on (``einsum("ij,jk,ik->i")`` would loop over n d²
    products without BLAS, about 10x slower: the largest cost of learning a day of windows at a 1 s hop)."""
    return np.sum((E @ P) * E, axis=1)


class DirectionalGLR:
    """max_j (J_jᵀ P (x - μ))² / (J_jᵀ P J_j): the GLR of a drift along the best known direction.

    ``update`` returns the maximum; ``last_glr`` (n, q) and ``last_drift`` (n, q) keep every direction's
    GLR and drift estimate of the last batch.
    """

    def __init__(self, *, mean: np.ndarray, precision: np.ndarray, directions: np.ndarray) -> None:
        self.mean = np.asarray(mean, float)
        P = np.asarray(precision, float)
        J = np.asarray(directions, float)
        if J.ndim != 2 or J.shape[0] != self.mean.shape[0] or J.shape[1] < 1:
            raise ConfigError(f"directions must be (d, q) with d = {self.mean.shape[0]}", field="directions")
        self._PJ = P @ J  # (d, q)
        self._info = np.einsum("dq,dq->q", J, self._PJ)  # J_jᵀ P J_j
        if np.any(self._info <= 0):
            raise ConfigError("a fault direction is zero", field="directions")
        self.last_glr = np.empty((0, J.shape[1]))
        self.last_drift = np.empty((0, J.shape[1]))

    def standardised(self, x: np.ndarray) -> np.ndarray:
        """z_j = J_jᵀ P (x - μ) / sqrt(J_jᵀ P J_j), (n, q); g_j = z_j²."""
        e = _rows(x, self.mean.shape[0]) - self.mean
        return (e @ self._PJ) / np.sqrt(self._info)

    def update(self, x: np.ndarray) -> np.ndarray:
        e = _rows(x, self.mean.shape[0]) - self.mean
        a = e @ self._PJ
        self.last_glr = a * a / self._info
        self.last_drift = a / self._info
        return self.last_glr.max(axis=1) if a.shape[0] else np.empty(0)


class Cusum:
    """S_t = max(0, S_(t-1) + (s_t - center) / spread - k) over the windows of statistic ``source``.

    ``last_reset`` is the index (running window count) of the last window with S = 0. With ``cap``, S is
    held at most at ``cap`` (anomalies that come and go: the sum then drains within cap / k windows of the
    change going away, instead of as long as it lasted).
    """

    def __init__(self, *, source, center: float, spread: float, k: float = 0.5, cap: float | None = None) -> None:
        if not spread > 0:
            raise ConfigError(f"spread must be positive, got {spread}", field="spread")
        self.source, self.center, self.spread, self.k = source, float(center), float(spread), float(k)
        self.cap = np.inf if cap is None else float(cap)
        self.value = 0.0
        self.count = 0
        self.last_reset = -1

    def update(self, x: np.ndarray) -> np.ndarray:
        s = self.source.update(x)
        out = np.empty(s.shape[0])
        for i, v in enumerate(s):
            self.value = min(self.cap, max(0.0, self.value + (v - self.center) / self.spread - self.k))
            if self.value == 0.0:
                self.last_reset = self.count
            out[i] = self.value
            self.count += 1
        return out

    def update_values(self, s: np.ndarray) -> np.ndarray:
        """The CUSUM over values of the source statistic already computed, (n,) → (n,)."""
        return np.array([self.step(float(v)) for v in np.asarray(s, float).ravel()])

    def step(self, s: float) -> float:
        """One window of the source statistic already computed."""
        self.value = min(self.cap, max(0.0, self.value + (s - self.center) / self.spread - self.k))
        if self.value == 0.0:
            self.last_reset = self.count
        self.count += 1
        return self.value


class DirectionalCusum:
    """Two-sided CUSUM per fault direction on the standardised projections u_j = z_j / s_j.

    S⁺_j ← max(0, S⁺_j + u_j - k), S⁻_j ← max(0, S⁻_j - u_j - k); the statistic is the largest of all
    2q sums. z_j = J_jᵀ P (x - μ) / sqrt(J_jᵀ P J_j) (see :meth:`DirectionalGLR.standardised`) and s_j its
    held-out nominal spread. A persistent drift along J_j of any sign accumulates window after window,
    which a single window's GLR cannot do; ``reset_window`` keeps, per sum, the last window at which it
    was zero, and ``argmax`` which sum is largest (its last zero is the onset estimate).
    """

    def __init__(self, *, scale: np.ndarray, k: float = 1.0) -> None:
        self.scale = np.asarray(scale, float)
        if self.scale.ndim != 1 or np.any(~(self.scale > 0)):
            raise ConfigError("CUSUM scales must be positive", field="scale")
        self.k = float(k)
        q = self.scale.shape[0]
        self.value = np.zeros(2 * q)
        self.count = 0
        self.reset_window = np.full(2 * q, -1, np.int64)
        self.argmax = 0

    def step(self, z: np.ndarray) -> float:
        """One window's standardised projections z (q,); returns max over directions and signs."""
        u = np.asarray(z, float) / self.scale
        self.value = np.maximum(0.0, self.value + np.concatenate([u, -u]) - self.k)
        self.reset_window[self.value == 0.0] = self.count
        self.count += 1
        self.argmax = int(np.argmax(self.value))
        return float(self.value[self.argmax])

    def update(self, z: np.ndarray) -> np.ndarray:
        """A batch (n, q) of standardised projections; returns (n,)."""
        zz = np.asarray(z, float)
        return np.array([self.step(row) for row in zz.reshape(-1, self.scale.shape[0])])


class Thresholded:
    """A statistic with its threshold: ``update(x)`` returns (statistic, exceeds) per window."""

    def __init__(self, *, statistic, threshold: float) -> None:
        if not np.isfinite(threshold):
            raise ConfigError(f"threshold must be finite, got {threshold}", field="threshold")
        self.statistic, self.threshold = statistic, float(threshold)

    def update(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s = self.statistic.update(x)
        return s, s >= self.threshold


@dataclass(frozen=True)
class Transition:
    kind: str  # "raised" or "cleared"
    window: int  # running window number


class AlarmState:
    """Alarm state machine with a minimum duration and raise/clear hysteresis.

    Raises after ``raise_windows`` consecutive windows with ratio = statistic / threshold ≥ 1 (or at once
    for an exceedance of an accumulating statistic, ``sustained``); clears after
    ``clear_windows`` consecutive windows with ratio < ``clear_ratio``. Between, the state holds.
    """

    def __init__(self, *, raise_windows: int = 2, clear_windows: int = 3, clear_ratio: float = 0.7) -> None:
        if raise_windows < 1 or clear_windows < 1:
            raise ConfigError("raise_windows and clear_windows must be at least 1", field="raise_windows")
        if not 0 < clear_ratio <= 1:
            raise ConfigError(f"clear_ratio must be in (0, 1], got {clear_ratio}", field="clear_ratio")
        self.raise_windows, self.clear_windows, self.clear_ratio = raise_windows, clear_windows, clear_ratio
        self.active = False
        self._above = 0
        self._below = 0
        self.count = 0

    def step(self, ratio: float, *, sustained: bool = False) -> str | None:
        """Feed one window's statistic/threshold ratio; returns "raised", "cleared" or None.

        ``sustained``: the exceedance comes from a statistic that already accumulates over windows (a
        CUSUM), whose own build-up is the minimum duration; it raises at once.
        """
        event = None
        if not self.active:
            self._above = self._above + 1 if ratio >= 1.0 else 0
            if self._above >= self.raise_windows or (sustained and ratio >= 1.0):
                self.active, self._below, event = True, 0, "raised"
        else:
            self._below = self._below + 1 if ratio < self.clear_ratio else 0
            if self._below >= self.clear_windows:
                self.active, self._above, event = False, 0, "cleared"
        self.count += 1
        return event
