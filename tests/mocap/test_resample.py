"""Resampling to the control rate: accuracy on a known sine, derivatives, angles, labels, errors."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_helpers import load_shared

from wbc.errors import MocapFormatError
from wbc.mocap import Interpolator, control_times, infer_support, resample, resample_labels

F = 1.3  # Hz


def _signal(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = 2 * np.pi * F
    x = np.stack([np.sin(w * t), 0.5 * np.cos(w * t) + 0.2], axis=-1)
    dx = np.stack([w * np.cos(w * t), -0.5 * w * np.sin(w * t)], axis=-1)
    return x, dx


@pytest.mark.parametrize(
    "rate,method,tol_x,tol_dx",
    [
        (30, "cubic", 2e-4, 5e-3),
        (120, "cubic", 1e-6, 5e-5),
        (100, "pchip", 1e-3, 0.05),
        (30, "linear", 2e-2, 0.5),
    ],
)
def test_sine_to_500_hz(rate: float, method: str, tol_x: float, tol_dx: float) -> None:
    t = np.arange(0, 2.0 + 1e-9, 1 / rate)
    x, _ = _signal(t)
    out = resample(t, x, rate=500.0, method=method)
    assert out.times.size == 1001 and out.times[1] - out.times[0] == pytest.approx(1 / 500)
    inner = (out.times > 0.1) & (out.times < 1.9)  # spline end conditions aside
    true_x, true_dx = _signal(out.times)
    assert np.abs(out.values - true_x)[inner].max() < tol_x
    assert np.abs(out.derivatives - true_dx)[inner].max() < tol_dx * 2 * np.pi * F


def test_irregular_times() -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(1 / 60, 1 / 20, 80))
    x, _ = _signal(t)
    f = Interpolator(t, x)
    q = np.linspace(t[2], t[-3], 777)
    true_x, true_dx = _signal(q)
    assert np.abs(f(q) - true_x).max() < 2e-3
    assert np.abs(f.derivative(q) - true_dx).max() < 0.05 * 2 * np.pi * F
    assert f(float(q[5])).shape == (2,)
    one = Interpolator(t, x[:, 0])
    assert one(q).shape == q.shape


def test_smoothing_spline_reduces_noise() -> None:
    rng = np.random.default_rng(4)
    t = np.arange(0, 3, 1 / 30)
    x, _ = _signal(t)
    noisy = x + rng.normal(0, 0.02, x.shape)
    q = np.arange(0.2, 2.8, 1 / 500)
    true_x, true_dx = _signal(q)
    smooth = Interpolator(t, noisy, "smoothing")
    plain = Interpolator(t, noisy, "cubic")
    assert np.sqrt(np.mean((smooth(q) - true_x) ** 2)) < 0.8 * np.sqrt(np.mean((plain(q) - true_x) ** 2))
    assert np.sqrt(np.mean((smooth.derivative(q) - true_dx) ** 2)) < 0.5 * np.sqrt(
        np.mean((plain.derivative(q) - true_dx) ** 2)
    )


def test_angles_are_unwrapped() -> None:
    t = np.arange(0, 2, 1 / 30)
    angle = 2.5 + 1.5 * t  # crosses +pi at t ~ 0.43
    wrapped = np.angle(np.exp(1j * angle))
    out = resample(t, wrapped[:, None], rate=500, unwrap=True)
    np.testing.assert_allclose(out.values[:, 0], 2.5 + 1.5 * out.times, atol=1e-9)
    np.testing.assert_allclose(out.derivatives[:, 0], 1.5, atol=1e-6)
    raw = resample(t, wrapped[:, None], rate=500)
    assert np.abs(raw.derivatives).max() > 50  # the jump that unwrap removes


def test_hold_outside_and_error_mode() -> None:
    t = np.arange(5.0)
    f = Interpolator(t, t**2)
    assert f(-1.0) == pytest.approx(0.0) and f(9.0) == pytest.approx(16.0)
    assert f.derivative(np.array([-1.0, 9.0])).tolist() == [0.0, 0.0]
    g = Interpolator(t, t**2, extrapolate="error")
    with pytest.raises(MocapFormatError, match="outside the sample range"):
        g(4.5)


def test_labels_previous_and_nearest() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.4])
    lab = np.array([0, 1, 2, 0])
    q = np.array([-0.05, 0.0, 0.04, 0.06, 0.19, 0.31, 0.35, 0.5])
    assert resample_labels(t, lab, q).tolist() == [0, 0, 0, 0, 1, 2, 2, 0]
    assert resample_labels(t, lab, q, mode="nearest").tolist() == [0, 0, 0, 1, 2, 0, 0, 0]


def test_support_phases_to_control_rate() -> None:
    sk = load_shared("walk1_subject1.bvh")
    ph = infer_support(sk)
    ct = control_times(sk.times[0], sk.times[-1], 500.0)
    fine = resample_labels(sk.times, ph.phase, ct)
    assert fine.size == ct.size == int(round(sk.duration * 500)) + 1
    assert set(np.unique(fine)) == set(np.unique(ph.phase))
    # every source sample's label is kept at the control sample at (or right after) its time
    idx = np.searchsorted(ct, sk.times - 1e-9)
    assert np.all(fine[np.clip(idx, 0, ct.size - 1)] == ph.phase)


def test_resample_errors() -> None:
    t = np.arange(5.0)
    with pytest.raises(MocapFormatError, match="strictly increasing; sample 3"):
        resample(np.array([0, 1, 2, 2, 3.0]), np.zeros(5), rate=10)
    with pytest.raises(MocapFormatError, match="non-finite value at sample 2, column 1"):
        resample(t, np.array([[0, 0], [0, 0], [0, np.nan], [0, 0], [0, 0]]), rate=10)
    with pytest.raises(MocapFormatError, match="unknown method 'quintic'"):
        resample(t, t, rate=10, method="quintic")
    with pytest.raises(MocapFormatError, match="exactly one of rate= or new_times="):
        resample(t, t)
    with pytest.raises(MocapFormatError, match="rate must be positive"):
        resample(t, t, rate=-5)


def test_smoothing_cutoff_is_the_half_amplitude_frequency() -> None:
    t = np.arange(0, 6, 1 / 30)
    q = np.arange(1.5, 4.5, 1 / 500)
    for f, lo, hi in ((1.0, 0.97, 1.01), (4.0, 0.42, 0.58), (10.0, 0.0, 0.05)):
        fit = Interpolator(t, np.sin(2 * np.pi * f * t), "smoothing", smoothing=4.0)
        amp = np.sqrt(2 * np.mean(fit(q) ** 2))
        assert lo < amp < hi, (f, amp)
