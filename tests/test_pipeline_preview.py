"""Stepping with the ZMP preview over the support plan (`stepping.balance_plan = "preview"`), closed loop in
MuJoCo, both robots: a walk and a kick at the human's pace; a 4-s one-leg stance under either plan."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from conftest import mocap_file

from wbc.closed_loop import ImitationConfig, with_options
from wbc.mocap.prepare import load_reference
from wbc.pipeline import run_imitation


def _preview() -> ImitationConfig:
    return with_options(ImitationConfig(controller="qp"), {"stepping.balance_plan": "preview"})


def test_preview_walk_takes_its_steps_at_the_humans_pace(robot):
    """walk1_subject1 at time scale 1: every step the plan keeps is lifted and lands, no fall, and the motion
    is not held for the weight shifts (tempo_ratio 1.01 on G1, 1.03 on TALOS; the reactive plan: 1.07, 1.05)."""
    ref = load_reference(robot, mocap_file("walk1_subject1.bvh"), 500.0)
    metrics, log = run_imitation(robot, ref, _preview())
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["steps_planned"] >= 1
    assert metrics["steps_lifted"] == metrics["steps_planned"]
    assert all(s["landed"] for s in log.steps)
    assert metrics["tempo_ratio"] <= 1.15


@pytest.mark.parametrize("clip", ["a14_s01_e01_skeleton3D.txt", "a15_s01_e01_skeleton3D.txt"])
def test_preview_kicks_lift_the_foot(robot, clip):
    """The MSR forward (a14) and side (a15) kicks: no fall, at the human's pace, the kicking sole well above the
    stepping clearance (apex ratio 0.51 / 0.54 on G1, 0.71 / 0.82 on TALOS: the swing's height yields to balance
    by λ, Eq. 16, and the G1's sole is small)."""
    ref = load_reference(robot, mocap_file(clip), 500.0)
    metrics, log = run_imitation(robot, ref, _preview())
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["steps_lifted"] == metrics["steps_planned"] == 1
    assert metrics["tempo_ratio"] <= 1.15
    assert metrics["swing_apex_ratio"] >= 0.45
    assert log.steps[0]["max_swing_clearance_m"] > 0.07  # above the stepping swing height


def _one_leg(robot, stance_code: int) -> SimpleNamespace:
    """The nominal pose, 1 s on both feet, 4 s on one (plan code 1: left, 2: right), 2 s on both."""
    rate = 500.0
    t = np.arange(0.0, 7.0, 1.0 / rate)
    th = np.tile(robot.q_nominal[7:], (len(t), 1))
    phase = np.zeros(len(t), dtype=int)
    phase[(t >= 1.0) & (t < 5.0)] = stance_code
    return SimpleNamespace(
        t=t, theta=th, theta_dot=np.zeros_like(th), phase=phase, t_mocap=t[::16], theta_mocap=th[::16]
    )


@pytest.mark.parametrize("plan", ["reactive", "preview"])
@pytest.mark.parametrize("stance_code", [1, 2])
def test_four_second_one_leg_stance_is_held(robot, stance_code, plan):
    """4 s on either leg, under either balance plan: no fall, the other sole lifted once, the measured ZMP never
    within 5 mm of the stance sole's edge (min margin 8.2-10.1 mm on G1, 34-42 mm on TALOS), the motion held
    only for the reactive weight shift (tempo_ratio 1.00 with the preview; 1.17 G1, 1.04 TALOS reactive)."""
    cfg = with_options(ImitationConfig(controller="qp"), {"stepping.balance_plan": plan})
    metrics, log = run_imitation(robot, _one_leg(robot, stance_code), cfg)
    assert not metrics["fell"], metrics["fall_time_s"]
    lifts = [0, 1] if stance_code == 1 else [1, 0]
    assert metrics["foot_lifts"] == lifts
    assert metrics["tempo_ratio"] <= (1.05 if plan == "preview" else 1.2)
    phase, margin = np.asarray(log.phase), np.asarray(log.margin)
    single = phase != 0
    assert single.sum() > 0.45 * 500 * 4.0
    assert metrics["zmp_edge_fraction_single"] == 0.0
    assert float(np.nanmin(margin[single])) > 0.005
