"""ZMP preview control (Kajita 2003) alone, on the cart-table model it is designed for (Eqs. 3-5)."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.balance.preview import ZMPPreview
from wbc.errors import ConfigError

DT, Z_C, G = 0.005, 0.7, 9.81


def _run(preview_seconds: float, t_step: float = 2.0, seconds: float = 5.0, step=(0.1, 0.05)):
    """The reference ZMP jumps from 0 to `step` at `t_step`; returns times, CoG, CoG acceleration, ZMP, ref."""
    pc = ZMPPreview(DT, Z_C, preview_seconds=preview_seconds)
    t = np.arange(0.0, seconds, DT)
    ref = np.where((t >= t_step)[:, None], np.asarray(step), 0.0)
    pc.reset(np.zeros(2))
    c, a, p = [], [], []
    for k in range(len(t)):
        ck, _, ak, pk = pc.step(ref[k : k + pc.n + 1])
        c.append(ck), a.append(ak), p.append(pk)
    return t, np.array(c), np.array(a), np.array(p), ref


def test_the_cog_moves_before_the_step_and_the_zmp_tracks_it():
    t, c, a, p, ref = _run(1.6)
    before = (t > 1.0) & (t < 2.0)
    assert np.abs(c[before]).max(axis=0).min() > 0.005  # the CoG leaves before the reference ZMP moves [m]
    assert np.all(c[t < 0.3] == pytest.approx(0.0, abs=1e-4))  # nothing to preview yet: at rest
    # from one period after the step on (the reference jumps; the model's ZMP, continuous, leads it by up to
    # 6 cm just before and is 2 cm short at the step's own sample)
    after = t >= 2.0 + 0.9 * DT
    assert np.abs(p[after] - ref[after]).max() < 0.01  # the ZMP tracks the step to < 1 cm
    assert np.abs(c[-1] - ref[-1]).max() < 0.005  # and the CoG ends over it
    # the model's ZMP is the cart-table ZMP of its own CoG (Eqs. 3-5: p = c − z_c c̈ / g)
    np.testing.assert_allclose(p, c - Z_C / G * a, atol=1e-12)


def test_a_short_preview_starts_later_and_tracks_worse():
    """The CoG's anticipation comes from the preview: with 0.1 s it barely moves 1 s before the step."""
    t, c_long, _, p_long, ref = _run(1.6)
    _, c_short, _, p_short, _ = _run(0.1)
    early = (t > 1.0) & (t < 1.5)
    assert np.abs(c_short[early]).max() < 0.2 * np.abs(c_long[early]).max()
    window = (t > 1.5) & (t < 2.5)
    assert np.abs(p_short[window] - ref[window]).max() > np.abs(p_long[window] - ref[window]).max()


def test_bad_parameters_are_refused():
    with pytest.raises(ConfigError, match=r"^ZMPPreview: need dt, z_c, preview_seconds, q_e, r > 0"):
        ZMPPreview(0.005, -0.7)
