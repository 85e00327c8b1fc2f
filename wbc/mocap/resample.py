"""Resampling mocap-rate signals (30/100/120 Hz or irregular) to a control rate, with derivatives.

`Interpolator` fits a smooth curve through samples ``values (T, D)`` taken at ``times (T,)`` and
evaluates values and time derivatives anywhere (e.g. joint angles theta_K and theta_dot_K for a
500 Hz controller).  Methods:

* ``"cubic"``: C2 cubic spline through the samples (scipy ``CubicSpline``, not-a-knot ends).
* ``"pchip"``: monotone piecewise cubic (C1, no overshoot between samples).
* ``"smoothing"``: cubic smoothing spline (scipy ``make_smoothing_spline``) for noisy Kinect
  data.  `smoothing` is its cut-off frequency in Hz (default 4 Hz): the spline's penalty is
  ``lam = 1 / (dt * (2 pi f_c)^4)`` with dt the median sample step, which puts the half-power point
  of its (approximately ``1 / (1 + lam dt w^4)``) frequency response at f_c.  (scipy's automatic
  GCV choice over-smooths badly on typical mocap signals, so it is not used.)
* ``"linear"``: piecewise linear (derivative piecewise constant).

Angles: ``unwrap=True`` unwraps every column (period 2 pi, radians) before fitting, so a joint
angle crossing +-pi is interpolated the short way; the output is the continuous (unwrapped)
angle.  Outside ``[times[0], times[-1]]`` values are held at the end samples and derivatives are
0 (`extrapolate="hold"`), or it is an error (`extrapolate="error"`).  Phase labels are resampled
by `resample_labels` (previous or nearest sample).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wbc.errors import MocapFormatError

METHODS = ("cubic", "pchip", "smoothing", "linear")


def _check_times(times: np.ndarray, what: str) -> np.ndarray:
    t = np.asarray(times, dtype=np.float64)
    if t.ndim != 1 or t.size < 2:
        raise MocapFormatError(f"{what}: times must be 1-D with at least 2 samples, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise MocapFormatError(f"{what}: times contain NaN/inf")
    d = np.diff(t)
    if not np.all(d > 0):
        k = int(np.flatnonzero(d <= 0)[0])
        raise MocapFormatError(
            f"{what}: times must be strictly increasing; sample {k + 1} (t={t[k + 1]}) <= sample {k} (t={t[k]})"
        )
    return t


class Interpolator:
    """Smooth interpolant of samples values (T, D) (or (T,)) at times (T,); see the module doc."""

    def __init__(
        self,
        times: np.ndarray,
        values: np.ndarray,
        method: str = "cubic",
        *,
        unwrap: bool = False,
        smoothing: float | None = None,
        extrapolate: str = "hold",
    ) -> None:
        t = _check_times(times, "Interpolator")
        v = np.asarray(values, dtype=np.float64)
        self._squeeze = v.ndim == 1
        if self._squeeze:
            v = v[:, None]
        if v.ndim != 2 or v.shape[0] != t.size:
            raise MocapFormatError(
                f"Interpolator: values must be (T={t.size}, D) or (T,), got {np.shape(values)}"
            )
        if not np.all(np.isfinite(v)):
            i, j = np.argwhere(~np.isfinite(v))[0]
            raise MocapFormatError(f"Interpolator: non-finite value at sample {i}, column {j}")
        if method not in METHODS:
            raise MocapFormatError(f"Interpolator: unknown method {method!r}; valid: {list(METHODS)}")
        if extrapolate not in ("hold", "error"):
            raise MocapFormatError(
                f"Interpolator: extrapolate must be 'hold' or 'error', got {extrapolate!r}"
            )
        if unwrap:
            v = np.asarray(np.unwrap(v, axis=0), dtype=np.float64)
        self.method = method
        # scipy on first use: reading and streaming a recording (`wbc stream-replay`) need numpy only
        from scipy.interpolate import (
            CubicSpline,
            PchipInterpolator,
            make_interp_spline,
            make_smoothing_spline,
        )

        self.extrapolate = extrapolate
        self.t0, self.t1 = float(t[0]), float(t[-1])
        self._value: Callable[[np.ndarray], np.ndarray]
        self._deriv: Callable[[np.ndarray], np.ndarray]
        if method == "smoothing":
            if t.size < 5:
                raise MocapFormatError("Interpolator: the smoothing spline needs at least 5 samples")
            f_c = 4.0 if smoothing is None else float(smoothing)
            if not (np.isfinite(f_c) and f_c > 0):
                raise MocapFormatError(
                    f"Interpolator: smoothing cut-off must be a positive Hz value, got {smoothing}"
                )
            lam = 1.0 / (float(np.median(np.diff(t))) * (2.0 * np.pi * f_c) ** 4)
            cols = [make_smoothing_spline(t, v[:, j], lam=lam) for j in range(v.shape[1])]
            dcols = [c.derivative() for c in cols]
            self._value = lambda q: np.stack([c(q) for c in cols], axis=-1)
            self._deriv = lambda q: np.stack([c(q) for c in dcols], axis=-1)
        else:
            if method == "cubic":
                f = CubicSpline(t, v, axis=0, bc_type="not-a-knot" if t.size > 3 else "natural")
            elif method == "pchip":
                f = PchipInterpolator(t, v, axis=0)
            else:
                f = make_interp_spline(t, v, k=1, axis=0)
            self._value = f
            self._deriv = f.derivative()

    def _clip(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tt = np.asarray(t, dtype=np.float64)
        outside = (tt < self.t0) | (tt > self.t1)
        if np.any(outside) and self.extrapolate == "error":
            bad = tt[outside].reshape(-1)[0]
            raise MocapFormatError(f"Interpolator: t={bad} outside the sample range [{self.t0}, {self.t1}]")
        return np.clip(tt, self.t0, self.t1), outside

    def _eval(self, t: float | np.ndarray, deriv: bool) -> np.ndarray:
        tc, outside = self._clip(t)
        out = np.asarray((self._deriv if deriv else self._value)(tc))
        if deriv and np.any(outside):
            out = np.where(outside[..., None], 0.0, out)
        return out[..., 0] if self._squeeze else out

    def __call__(self, t: float | np.ndarray) -> np.ndarray:
        """Values at time(s) t: shape t.shape + (D,) (or t.shape for 1-D input)."""
        return self._eval(t, False)

    def derivative(self, t: float | np.ndarray) -> np.ndarray:
        """Time derivatives (units of values per second) at time(s) t, same shape as __call__."""
        return self._eval(t, True)


@dataclass
class Resampled:
    """Output of `resample`: times (N,), values (N, D) and their time derivatives (N, D)."""

    times: np.ndarray
    values: np.ndarray
    derivatives: np.ndarray


def control_times(t0: float, t1: float, rate: float) -> np.ndarray:
    """Times t0, t0 + 1/rate, ... up to t1 (inclusive within 1e-9 s) for a control rate in Hz."""
    if not (np.isfinite(rate) and rate > 0):
        raise MocapFormatError(f"control_times: rate must be positive, got {rate}")
    n = int(np.floor((t1 - t0) * rate + 1e-9)) + 1
    return t0 + np.arange(max(n, 1)) / rate


def resample(
    times: np.ndarray,
    values: np.ndarray,
    rate: float | None = None,
    new_times: np.ndarray | None = None,
    *,
    method: str = "cubic",
    unwrap: bool = False,
    smoothing: float | None = None,
) -> Resampled:
    """Resample values (T, D) at times (T,) to `rate` Hz over the same span, or to `new_times`."""
    if (rate is None) == (new_times is None):
        raise MocapFormatError("resample: give exactly one of rate= or new_times=")
    f = Interpolator(times, values, method, unwrap=unwrap, smoothing=smoothing)
    nt = (
        control_times(f.t0, f.t1, float(rate))
        if rate is not None
        else np.asarray(new_times, dtype=np.float64)
    )
    return Resampled(times=nt, values=f(nt), derivatives=f.derivative(nt))


def resample_labels(
    times: np.ndarray, labels: np.ndarray, new_times: np.ndarray, mode: str = "previous"
) -> np.ndarray:
    """Integer labels (T,) at times (T,) -> labels at new_times: the previous sample's or the nearest."""
    t = _check_times(times, "resample_labels")
    lab = np.asarray(labels)
    if lab.shape[0] != t.size:
        raise MocapFormatError(f"resample_labels: {lab.shape[0]} labels for {t.size} times")
    nt = np.asarray(new_times, dtype=np.float64)
    if mode == "previous":
        idx = np.searchsorted(t, nt, side="right") - 1
    elif mode == "nearest":
        idx = np.searchsorted(t, nt)
        idx = np.clip(idx, 1, t.size - 1)
        left_closer = (nt - t[idx - 1]) <= (t[idx] - nt)
        idx = np.where(left_closer, idx - 1, idx)
    else:
        raise MocapFormatError(f"resample_labels: mode must be 'previous' or 'nearest', got {mode!r}")
    return lab[np.clip(idx, 0, t.size - 1)]
