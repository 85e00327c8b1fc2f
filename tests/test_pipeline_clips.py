"""Imitation of real recordings on G1 in MuJoCo (issue: end to end). Short segments keep the suite fast."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from conftest import mocap_file, role_joint

from wbc.balance import SteppingConfig
from wbc.balance.stabilizers import StabilizerConfig
from wbc.closed_loop import ImitationConfig, make_controller, with_options
from wbc.errors import ConfigError
from wbc.metrics import METRIC_KEYS
from wbc.mocap.prepare import load_reference
from wbc.outputs import config_dict
from wbc.pipeline import run_imitation

CLIPS = {
    "cmu-13_26.bvh": 10.0,  # directing traffic, waving
    "a01_s01_e01_skeleton3D.txt": None,  # Kinect (MSR Action3D) high arm wave, 3.6 s
    "Boxing_Toes.bvh": 10.0,  # warm-up and punches
}


@pytest.fixture(scope="module")
def references(robot):
    return {name: load_reference(robot, mocap_file(name), 500.0) for name in CLIPS}


@pytest.mark.parametrize("controller", ["qp", "analytic"])
@pytest.mark.parametrize("clip", list(CLIPS))
def test_clip_without_fall(robot, references, clip, controller):
    """No fall, the ZMP inside, no fallback (TALOS under analytic fell on cmu-13_26 at 3.24 s and Boxing_Toes at
    7.62 s with its stabilizers engaged only in a step)."""
    metrics, _ = run_imitation(
        robot, references[clip], ImitationConfig(controller=controller, seconds=CLIPS[clip])
    )
    for key in METRIC_KEYS:
        assert key in metrics
    assert not metrics["fell"], metrics
    assert metrics["zmp_inside_fraction"] >= 0.99, metrics
    assert metrics["fallback_count"] == 0 and metrics["truncated_count"] == 0


def test_embedded_default_motion(robot):
    """The main job without a file: waving while squatting (the paper's Fig. 4 motion)."""
    metrics, log = run_imitation(robot, load_reference(robot, None, 500.0), ImitationConfig(controller="qp"))
    assert not metrics["fell"] and metrics["zmp_inside_fraction"] >= 0.99
    knee = role_joint(robot, "left", "knee")
    q = np.asarray(log.q)
    assert np.ptp(q[:, 7 + knee]) > 0.3  # the robot does squat


def test_direct_falls_on_boxing_while_qp_does_not(request, robot):
    """Full Boxing_Toes (the boxer goes down to the canvas and gets up): θ_K copied to the servos is not
    dynamically stable; the QP controller stays up."""
    ref = load_reference(robot, mocap_file("Boxing_Toes.bvh"), 500.0)
    direct, _ = run_imitation(robot, ref, ImitationConfig(controller="direct"))
    assert direct["fell"] or direct["zmp_inside_fraction"] < 1.0
    qp, _ = run_imitation(robot, ref, ImitationConfig(controller="qp"))
    assert not qp["fell"]
    assert qp["motion_seconds"] > 30.0


def test_strict_section_ii_stack_stands_on_the_waving_clip(request, robot, references):
    """qp-strict with its default stack, the paper's Section II (`qp_stack` "eq13": imitation in the null space
    of balance, no λ level), on the first 10 s of cmu-13_26: no fall, the ZMP inside. (With the λ level,
    "eq19", the strict hierarchy fell there at 9.38 s, measured; see `ImitationConfig.qp_stack`.)"""
    cfg = ImitationConfig(controller="qp-strict", seconds=10.0)
    controller = make_controller(robot, cfg)
    assert controller.config.stack == "eq13" and controller.config.mode == "strict"
    metrics, log = run_imitation(robot, references["cmu-13_26.bvh"], cfg)
    assert not metrics["fell"], metrics
    assert metrics["zmp_inside_fraction"] >= 0.99, metrics
    assert metrics["fallback_count"] == 0 and metrics["truncated_count"] == 0
    assert log.t[-1] - log.t[0] > 9.9


def test_qp_stack_is_checked_and_defaults_per_controller():
    with pytest.raises(
        ConfigError, match=r"^unknown qp_stack 'eq15'; valid: eq19, eq13 \(or None: per controller\)$"
    ):
        ImitationConfig(qp_stack="eq15")
    assert ImitationConfig(controller="qp").resolved_qp_stack == "eq19"
    assert ImitationConfig(controller="qp-strict").resolved_qp_stack == "eq13"
    assert ImitationConfig(controller="qp-strict", qp_stack="eq19").resolved_qp_stack == "eq19"
    # a copy for another controller (`wbc compare`) takes that controller's default
    strict = dataclasses.replace(ImitationConfig(controller="qp"), controller="qp-strict")
    assert strict.resolved_qp_stack == "eq13" and config_dict(strict)["qp_stack"] == "eq13"


@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan"), float("inf")])
def test_seconds_and_min_single_support_are_checked(seconds):
    with pytest.raises(
        ConfigError, match=r"^seconds must be a finite number > 0 \(or None for the whole motion\), got "
    ):
        ImitationConfig(seconds=seconds)
    with pytest.raises(ConfigError, match=r"^min_single_support must be > 0 \[s\], got "):
        SteppingConfig(min_single_support=min(seconds, 0.0))
    with pytest.raises(ConfigError, match=r"^swing_follow_land_speed must be > 0 \[m/s\], got "):
        SteppingConfig(swing_follow_land_speed=min(seconds, 0.0))


def test_a_tick_without_a_zmp_is_counted_and_metrics_json_is_strict(robot, references, tmp_path):
    """qp-strict (eq19) on the first 3 s of cmu-13_26 has ticks with no sole loaded (it falls: 43 such ticks
    at 1.21-1.30 s on the G1, 50 on TALOS): they count as outside the polygon and in zmp_missing_ticks; the least margin is
    over the ticks with a ZMP, and metrics.json is strict JSON (it held -Infinity)."""
    import json

    from wbc.pipeline import imitate

    metrics = imitate(
        robot,
        references["cmu-13_26.bvh"],
        ImitationConfig(controller="qp-strict", seconds=3.0, qp_stack="eq19"),
        tmp_path,
        False,
    )
    assert metrics["zmp_missing_ticks"] >= 1  # (the case under test; a controller change may remove it)
    n = round(metrics["motion_seconds"] * 500) + 1
    assert metrics["zmp_inside_fraction"] <= 1.0 - metrics["zmp_missing_ticks"] / n + 1e-12
    margin = np.load(tmp_path / "trajectories.npz")["margin"]
    assert np.sum(margin == -np.inf) == metrics["zmp_missing_ticks"]
    assert metrics["min_zmp_margin_m"] == np.min(margin[np.isfinite(margin)]) < 0.0

    def refuse(name):
        raise ValueError(name)

    saved = json.loads((tmp_path / "metrics.json").read_text(), parse_constant=refuse)
    assert saved["zmp_missing_ticks"] == metrics["zmp_missing_ticks"]


def test_bend_stands_with_the_soles_flat(robot):
    """The MSR bend (a13, whole clip, qp, default options): no fall in double support (it fell at 2.69 s on
    the G1 before the CoG stabilizer was engaged on both feet), the measured ZMP < 5 mm from the polygon's
    edge on 0.30 % of the ticks on G1, 0.22 % on TALOS (0.22 % and 0.30 % before the settle was bounded in
    rate): λ (Eq. 16) also at the ZMP 0.15 s ahead
    (`QPConfig.lambda_lead`; 2.32 % and 1.87 % 0.1 s ahead, 8.2 % and 3.0 % at the measured ZMP alone
    when the lead came, 10.5 % and 3.8 % before the
    angular-momentum damping, 49.9 % and 49.4 % before the stabilizer, 13.3 % and 6.5 % before the foot damping
    on both feet, `test_foot_damping_on_both_feet_keeps_the_soles_flatter`)."""
    ref = load_reference(robot, mocap_file("a13_s01_e01_skeleton3D.txt"), 500.0)
    metrics, _ = run_imitation(robot, ref, ImitationConfig(controller="qp"))
    assert not metrics["fell"], metrics["fall_time_s"]
    assert metrics["zmp_edge_fraction"] < 0.015  # (θ_K perturbed by 1e-9 rad: at most 0.75 %, 0.45 %)
    no_lead, _ = run_imitation(
        robot, ref, with_options(ImitationConfig(controller="qp"), {"qp.lambda_lead": 0.0})
    )
    assert metrics["zmp_edge_fraction"] < 0.7 * no_lead["zmp_edge_fraction"]


def test_analytic_bend_damps_the_upper_bodys_spin(robot):
    """The MSR bend (a13, whole clip) under the analytic controller: with the upper body's angular momentum damped
    as imitation yields (`AnalyticConfig.w_angular_momentum`, the robot's `[analytic]` weight) the measured ZMP is
    < 5 mm from the polygon's edge on 0.08 % of the G1's ticks and 0.07 % of TALOS's; with Eq. 14 exactly (w 0)
    on 23.5 % and 22.7 % (with λ 0.1 s ahead, `analytic.lambda_lead`; 8.6 % and 11.5 % at the measured ZMP's λ;
    TALOS's feet left the floor for 30 ms in its rocking); no fall either way."""
    ref = load_reference(robot, mocap_file("a13_s01_e01_skeleton3D.txt"), 500.0)
    damped, _ = run_imitation(robot, ref, ImitationConfig(controller="analytic"))
    exact, _ = run_imitation(
        robot, ref, with_options(ImitationConfig(controller="analytic"), {"analytic.w_angular_momentum": 0.0})
    )
    assert not damped["fell"] and not exact["fell"], (damped["fall_time_s"], exact["fall_time_s"])
    assert damped["zmp_edge_fraction"] < 0.01
    assert damped["zmp_edge_fraction"] < 0.2 * exact["zmp_edge_fraction"]


# where the foot damping on both feet shows (qp, whole clips, edge share with the default gains / at the step's
# gain on both feet too (`ankle_damping_both_feet` 5) / only while stepping): the G1's bend 0.15 / 0.30 / 1.27 %,
# TALOS's cmu-13_26 1.46 / 2.25 / 3.18 % (TALOS's bend 0.07 / 0.22 / 0 %: it stands flat either way since the
# settle is bounded in rate)
_FOOT_DAMPING_CLIP = {"g1": "a13_s01_e01_skeleton3D.txt", "talos": "cmu-13_26.bvh"}


def test_foot_damping_on_both_feet_keeps_the_soles_flatter(robot):
    """The ankle damping engaged on both feet too (`stabilizer.ankle_when` "auto"), at its both-feet gain: a
    lower edge share than at the step's gain, and than with it only in a step; no fall in any. (With the held
    soles' follow off, `stabilizer.sole_follow_tau` 0: with it TALOS's soles stay as flat at either gain on
    cmu-13_26, 1.45 / 1.44 %.)"""
    ref = load_reference(robot, mocap_file(_FOOT_DAMPING_CLIP[robot.config.name]), 500.0)
    base = with_options(ImitationConfig(controller="qp"), {"stabilizer.sole_follow_tau": 0.0})
    runs = [
        run_imitation(robot, ref, with_options(base, options))[0]
        for options in (
            {},
            {"stabilizer.ankle_damping_both_feet": 5.0},
            {"stabilizer.ankle_when": "stepping"},
        )
    ]
    assert not any(m["fell"] for m in runs)
    default, step_gain, stepping_only = (m["zmp_edge_fraction"] for m in runs)
    assert default < 0.85 * step_gain and step_gain < stepping_only


def test_stabilizer_when_choices() -> None:
    """dcm_when and ankle_when: "auto" (the default) engages on both feet under every controller, "stepping"
    only in a step; a bad value is named."""
    st = StabilizerConfig()
    assert st.dcm_always("qp") and st.ankle_always("qp-strict") and st.ankle_always("analytic")
    assert st.dcm_always("analytic-eq19") and StabilizerConfig(ankle_when="always").ankle_always("analytic")
    assert not StabilizerConfig(dcm_when="stepping").dcm_always("qp")
    with pytest.raises(ConfigError, match=r"ankle_when must be one of auto, stepping, always; got 'flat'"):
        StabilizerConfig(ankle_when="flat")


def test_foot_damping_gain_per_phase() -> None:
    """The foot damping is `ankle_damping_both_feet` with no step under way and `ankle_damping` in one, under
    every controller; a bad gain is named."""
    st = StabilizerConfig()
    assert st.ankle_gain(False) == st.ankle_damping_both_feet == 11.0
    assert st.ankle_gain(True) == st.ankle_damping == 5.0
    with pytest.raises(
        ConfigError, match=r"ankle_damping_both_feet must be a finite number >= 0 \[rad/\(s·m\)\]; got -1.0"
    ):
        StabilizerConfig(ankle_damping_both_feet=-1.0)


def test_stabilizer_admittance_per_controller() -> None:
    """The analytic controllers' ZMP admittance is `analytic_admittance_scale` of the QP's (1 by default); 0 turns
    both off."""
    st = StabilizerConfig()
    assert st.admittance("qp") == st.admittance("qp-strict") == st.zmp_admittance == 5.0
    assert st.admittance("analytic") == st.admittance("analytic-eq19") == 5.0
    half = StabilizerConfig(analytic_admittance_scale=0.5)
    assert half.admittance("analytic") == 2.5 and half.admittance("qp") == 5.0
    assert StabilizerConfig(zmp_admittance=0.0).admittance("analytic") == 0.0
    with pytest.raises(ConfigError, match=r"analytic_admittance_scale must be a finite number >= 0; got nan"):
        StabilizerConfig(analytic_admittance_scale=float("nan"))


def test_qp_and_analytic_options_apply_to_the_default_configs(robot) -> None:
    """`qp.X` / `analytic.X` (benchmarks' --set) start from the configs the run would use, and reach the
    controller; an unknown one lists the valid names."""
    cfg = with_options(ImitationConfig(controller="qp"), {"qp.torque_limits": True, "qp.torque_ratio": 0.5})
    assert cfg.qp is not None and cfg.qp.stack == "eq19"
    ctrl = make_controller(robot, cfg)
    assert [type(c).__name__ for c in ctrl.stack.inequalities] == ["GravityTorqueLimits"]
    an = with_options(ImitationConfig(controller="analytic"), {"analytic.damping": 0.05})
    assert an.analytic is not None and an.analytic.damping == 0.05
    # set together, a top-level option the nested default depends on counts (the order of the keys not)
    for options in ({"qp_stack": "eq13", "qp.w_balance": 300.0}, {"qp.w_balance": 300.0, "qp_stack": "eq13"}):
        both = with_options(ImitationConfig(controller="qp-strict"), options)
        assert both.qp is not None and (both.qp.stack, both.qp.w_balance) == ("eq13", 300.0), options
    analytic = with_options(ImitationConfig(), {"analytic_damping": 0.07, "analytic.n": 2.0})
    assert analytic.analytic is not None and analytic.analytic.damping == 0.07
    with pytest.raises(ConfigError, match=r"^unknown option 'qp.torque'; valid qp\.\*: .*torque_limits"):
        with_options(ImitationConfig(), {"qp.torque": 1})
