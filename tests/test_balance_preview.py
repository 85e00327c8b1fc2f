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


def _plan(rate: float) -> np.ndarray:
    """1 s double, 0.5 s left single, 0.2 s double, 0.5 s right single, 1 s double."""
    parts = [(0, 1.0), (1, 0.5), (0, 0.2), (2, 0.5), (0, 1.0)]
    return np.concatenate([np.full(int(round(s * rate)), code) for code, s in parts])


def test_support_preview_reference_zmp_over_the_plan(robot):
    """The reference ZMP is the stance sole's centre in single support, the middle of the soles in long
    double supports, continuous in between, and the second stance is the sole where the first swing landed."""
    import pinocchio as pin

    from wbc.balance.preview import SupportPreview

    rate = 100.0
    planned = _plan(rate)
    q = robot.q_nominal.copy()
    theta = np.repeat(q[None, 7:], len(planned), axis=0)
    sp = SupportPreview(robot, planned, theta, rate, n=160, transition_seconds=0.3)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    soles = {s: data.oMf[robot.sole_frame_id[s]] for s in ("left", "right")}
    centre = {
        s: (soles[s].rotation @ robot.config.soles[s].sensors.mean(axis=0) + soles[s].translation)[:2]
        for s in soles
    }
    sp.anchor(0, soles)
    p = sp.p_ref
    left, right = planned == 1, planned == 2
    np.testing.assert_allclose(p[left], np.broadcast_to(centre["left"], p[left].shape), atol=1e-9)
    # θ_K is the nominal pose throughout: the right sole lands where it was, so the second stance is there
    np.testing.assert_allclose(p[right], np.broadcast_to(centre["right"], p[right].shape), atol=1e-6)
    np.testing.assert_allclose(p[:50], np.broadcast_to(0.5 * (centre["left"] + centre["right"]), (50, 2)))
    width = float(np.linalg.norm(centre["left"] - centre["right"]))
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert steps.max() < 0.5 * width  # no jump: the transitions are spread over samples
    assert sp.window(0).shape == (161, 2) and sp.window(len(p) - 1).shape == (1, 2)


def test_support_preview_moves_the_zmp_onto_the_stance_sole_before_the_lift(robot):
    """Along the preview the model's ZMP is at the stance sole's centre (< 1 cm) when the swing sole lifts, the
    CoG on its way there (a third of the way at least: it sways less than the soles are apart, as in walking),
    having started half a second before."""
    import pinocchio as pin

    from wbc.balance.preview import SupportPreview

    rate = 200.0
    planned = _plan(rate)
    q = robot.q_nominal.copy()
    sp = SupportPreview(robot, planned, np.repeat(q[None, 7:], len(planned), axis=0), rate, n=320)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    soles = {s: data.oMf[robot.sole_frame_id[s]] for s in ("left", "right")}
    sp.anchor(0, soles)
    com = pin.centerOfMass(robot.model, data, q)
    pc = ZMPPreview(1.0 / rate, float(com[2]), 1.6)
    pc.reset(sp.p_ref[0])
    out = [pc.step(sp.window(k)) for k in range(len(planned))]
    cs, ps = np.array([o[0] for o in out]), np.array([o[3] for o in out])
    lift = int(np.flatnonzero(planned == 1)[0])
    assert np.linalg.norm(ps[lift] - sp.p_ref[lift]) < 0.01
    start, goal = sp.p_ref[0], sp.p_ref[lift]
    assert float((cs[lift] - start) @ (goal - start)) > np.linalg.norm(goal - start) ** 2 / 3
    assert np.linalg.norm(cs[lift - int(0.5 * rate)] - start) > 0.005  # it left before the lift
