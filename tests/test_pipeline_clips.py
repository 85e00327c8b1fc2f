"""Imitation of real recordings on G1 in MuJoCo (issue: end to end). Short segments keep the suite fast."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import mocap_file

from wbc.errors import ConfigError
from wbc.pipeline import METRIC_KEYS, ImitationConfig, load_reference, make_controller, run_imitation

CLIPS = {
    "cmu-13_26.bvh": 10.0,  # directing traffic, waving
    "a01_s01_e01_skeleton3D.txt": None,  # Kinect (MSR Action3D) high arm wave, 3.6 s
    "Boxing_Toes.bvh": 10.0,  # warm-up and punches
}


@pytest.fixture(scope="module")
def references(g1):
    return {name: load_reference(g1, mocap_file(name), 500.0) for name in CLIPS}


@pytest.mark.parametrize("controller", ["qp", "analytic"])
@pytest.mark.parametrize("clip", list(CLIPS))
def test_clip_without_fall(g1, references, clip, controller):
    metrics, _ = run_imitation(
        g1, references[clip], ImitationConfig(controller=controller, seconds=CLIPS[clip])
    )
    for key in METRIC_KEYS:
        assert key in metrics
    assert not metrics["fell"], metrics
    assert metrics["zmp_inside_fraction"] >= 0.99, metrics
    assert metrics["fallback_count"] == 0 and metrics["truncated_count"] == 0


def test_embedded_default_motion(g1):
    """The main job without a file: waving while squatting (the paper's Fig. 4 motion)."""
    metrics, log = run_imitation(g1, load_reference(g1, None, 500.0), ImitationConfig(controller="qp"))
    assert not metrics["fell"] and metrics["zmp_inside_fraction"] >= 0.99
    knee = g1.joint_index["left_knee_joint"]
    q = np.asarray(log.q)
    assert np.ptp(q[:, 7 + knee]) > 0.3  # the robot does squat


def test_direct_falls_on_boxing_while_qp_does_not(g1):
    """Full Boxing_Toes (the boxer goes down to the canvas and gets up): θ_K copied to the servos is not
    dynamically stable; the QP controller stays up."""
    ref = load_reference(g1, mocap_file("Boxing_Toes.bvh"), 500.0)
    direct, _ = run_imitation(g1, ref, ImitationConfig(controller="direct"))
    assert direct["fell"] or direct["zmp_inside_fraction"] < 1.0
    qp, _ = run_imitation(g1, ref, ImitationConfig(controller="qp"))
    assert not qp["fell"]
    assert qp["motion_seconds"] > 30.0


def test_strict_section_ii_stack_stands_on_the_waving_clip(g1, references):
    """qp-strict with the paper's Section II stack (`qp_stack="eq13"`: imitation in the null space of
    balance, no λ level) on the first 10 s of cmu-13_26: no fall, the ZMP inside. (With the default λ level,
    "eq19", the strict hierarchy fell there at 9.38 s, measured; see `ImitationConfig.qp_stack`.)"""
    cfg = ImitationConfig(controller="qp-strict", seconds=10.0, qp_stack="eq13")
    controller = make_controller(g1, cfg)
    assert controller.config.stack == "eq13" and controller.config.mode == "strict"
    metrics, log = run_imitation(g1, references["cmu-13_26.bvh"], cfg)
    assert not metrics["fell"], metrics
    assert metrics["zmp_inside_fraction"] >= 0.99, metrics
    assert metrics["fallback_count"] == 0 and metrics["truncated_count"] == 0
    assert log.t[-1] - log.t[0] > 9.9


def test_qp_stack_is_checked():
    with pytest.raises(ConfigError, match=r"^unknown qp_stack 'eq15'; valid: eq19, eq13$"):
        ImitationConfig(qp_stack="eq15")
