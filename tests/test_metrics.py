"""The balance and pace metrics of a run (`wbc.metrics`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from conftest import mocap_file

from wbc.closed_loop import ImitationConfig
from wbc.metrics import (
    RunLog,
    balance_margin_metrics,
    human_single_supports,
    static_effort_metrics,
    tempo_ratio,
)
from wbc.mocap.prepare import load_reference
from wbc.pipeline import run_imitation


def test_edge_fraction_counts_ticks_near_the_boundary_and_without_a_zmp():
    log = RunLog()
    log.margin = [0.01, 0.004, -np.inf, 0.02, 0.0049, 0.03]
    log.phase = [0, 0, 1, 1, 2, 0]
    m = balance_margin_metrics(log)
    assert m["zmp_edge_fraction"] == pytest.approx(3 / 6)
    assert m["zmp_edge_fraction_double"] == pytest.approx(1 / 3)
    assert m["zmp_edge_fraction_single"] == pytest.approx(2 / 3)
    assert m["zmp_margin_p05_m"] == pytest.approx(np.percentile([0.01, 0.004, 0.02, 0.0049, 0.03], 5))
    log.phase = [0] * 6
    assert balance_margin_metrics(log)["zmp_edge_fraction_single"] is None


def test_tempo_ratio_and_human_single_supports():
    log = RunLog()
    log.t = list(np.linspace(0.0, 2.0, 11))
    log.t_motion = list(np.minimum(np.linspace(0.0, 2.0, 11), 1.0))  # held for the second half
    assert tempo_ratio(log) == pytest.approx(2.0)
    assert human_single_supports(SimpleNamespace(phase=np.array([0, 1, 1, 0, 2, 2, 1, 0, 0, 2]))) == 4
    assert human_single_supports(SimpleNamespace(phase=np.zeros(5))) == 0


def test_a_walk_reports_its_steps_apex_and_tempo(g1):
    """walk1_subject1 at x2 (qp): 3 human single supports, 3 steps planned and lifted; the swing soles rise
    a measured fraction of the reference's apex; the run waits for weight shifts, so its tempo is slower."""
    ref = load_reference(g1, mocap_file("walk1_subject1.bvh"), 500.0, time_scale=2.0)
    metrics, _ = run_imitation(g1, ref, ImitationConfig(controller="qp"))
    assert not metrics["fell"] and metrics["human_single_supports"] == 3 == metrics["steps_lifted"]
    assert 0.2 < metrics["swing_apex_ratio"] <= metrics["swing_apex_ratio_median"] < 3.0
    assert metrics["tempo_ratio"] > 1.15  # (the weight shifts are waited for: #16's target is <= 1.15)
    assert 0.0 <= metrics["zmp_edge_fraction"] <= 1.0 and metrics["zmp_margin_p05_m"] is not None


def test_static_effort_metrics_against_pinocchio(robot) -> None:
    """The largest gravity torque over the effort limit of the joints that carry no foot, and the share of
    postures with one beyond, against pinocchio's generalized gravity at each posture; the nominal stance holds."""
    rng = np.random.default_rng(7)
    upper = robot.indices(robot.config.upper_body)
    postures = [robot.q_nominal.copy()]
    for _ in range(20):
        q = robot.q_nominal.copy()
        q[7 + upper] = robot.random_configuration(rng, margin=0.05)[7 + upper]
        postures.append(q)
    q = np.array(postures)
    m = static_effort_metrics(robot, q)
    feet = set()
    for fid in robot.sole_frame_id.values():
        j = robot.model.frames[fid].parentJoint
        while j > 0:
            feet.add(robot.model.joints[j].idx_v)
            j = robot.model.parents[j]
    cols = [c for c in range(6, robot.nv) if c not in feet and robot.model.effortLimit[c] > 0]
    data = robot.model.createData()
    tau_max = robot.model.effortLimit[cols]
    ratio = np.array(
        [np.max(np.abs(pin.computeGeneralizedGravity(robot.model, data, qk)[cols]) / tau_max) for qk in q]
    )
    assert ratio[0] < 1.0
    assert m["static_effort_ratio_max"] == pytest.approx(ratio.max(), rel=1e-12)
    assert m["static_effort_over_fraction"] == pytest.approx(np.mean(ratio > 1.0), abs=1e-12)
    assert static_effort_metrics(robot, np.zeros((0, robot.nq))) == {
        "static_effort_ratio_max": None,
        "static_effort_over_fraction": None,
    }
