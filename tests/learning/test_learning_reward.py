"""Reward of Eq. (24), error measures of Eqs. (25)-(26) and the automatic scales a, b."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.errors import LearningError
from wbc.learning import auto_scales, delta_kin, delta_zmp, reward


@pytest.mark.parametrize("gamma", [0.0, 0.3, 0.5, 1.0])
def test_reward_is_one_without_errors(gamma: float) -> None:
    assert reward(0.0, 0.0, gamma, 2.0, 3.0) == 1.0


def test_reward_formula_and_range() -> None:
    r = reward(0.01, 0.2, 0.4, 100.0, 5.0)
    assert r == pytest.approx(0.4 / (1 + 1.0) + 0.6 / (1 + 1.0))
    vals = reward(np.array([0.0, 1e-3, 1e3]), np.array([0.0, 1.0, 1e3]), 0.5, 10.0, 10.0)
    assert vals.shape == (3,) and np.all(vals > 0) and np.all(vals <= 1)


def test_reward_decreases_in_each_error() -> None:
    d = np.linspace(0.0, 2.0, 21)
    r_zmp = reward(d, 0.1, 0.6, 3.0, 2.0)
    r_kin = reward(0.1, d, 0.6, 3.0, 2.0)
    assert np.all(np.diff(r_zmp) < 0) and np.all(np.diff(r_kin) < 0)


def test_gamma_weighting() -> None:
    # gamma = 1: only stability counts; gamma = 0: only fidelity counts
    assert reward(0.5, 0.0, 1.0, 1.0, 1.0) == pytest.approx(1 / 1.5)
    assert reward(0.5, 7.0, 1.0, 1.0, 1.0) == pytest.approx(1 / 1.5)
    assert reward(3.0, 0.5, 0.0, 1.0, 1.0) == pytest.approx(1 / 1.5)
    # a larger gamma punishes the ZMP error more than the same joint error
    assert reward(1.0, 0.0, 0.8, 1.0, 1.0) < reward(0.0, 1.0, 0.8, 1.0, 1.0)


def test_delta_zmp_eq25() -> None:
    x_zmp = np.array([[0.0, 0.0], [0.03, 0.04], [0.0, 0.1]])
    assert delta_zmp(x_zmp, [0.0, 0.0]) == pytest.approx((0 + 0.0025 + 0.01) / 3)
    # support-polygon centre re-computed at every step
    x_p = np.array([[0.0, 0.0], [0.03, 0.04], [0.0, 0.1]])
    assert delta_zmp(x_zmp, x_p) == 0.0
    with pytest.raises(LearningError, match=r"x_p has shape \(3,\), expected \(2,\) or \(3, 2\)"):
        delta_zmp(x_zmp, [0.0, 0.0, 0.0])


def test_delta_kin_eq26() -> None:
    q = np.zeros((4, 3))
    q_kin = np.tile([0.1, 0.2, -0.2], (4, 1))
    assert delta_kin(q, q_kin) == pytest.approx(0.09)
    with pytest.raises(LearningError, match=r"shape mismatch: q has shape \(4, 3\) but q_kin has \(4, 2\)"):
        delta_kin(q, q_kin[:, :2])
    with pytest.raises(LearningError, match="non-finite"):
        delta_kin(q, np.full((4, 3), np.nan))


def test_auto_scales_follow_eq24_not_the_swapped_text() -> None:
    q_min = np.array([-1.0, -2.0, 0.0])
    q_max = np.array([1.0, 0.0, 1.0])
    d_center = 0.05  # m
    a, b = auto_scales(q_min, q_max, d_center, s=2.0)
    assert a == pytest.approx(2.0 / 0.05**2)  # multiplies Delta_ZMP (m^2)
    assert b == pytest.approx(2.0 / 9.0)  # multiplies Delta_KIN (rad^2); ||q_max - q_min||^2 = 4 + 4 + 1
    # ZMP on the polygon boundary and a joint error as large as the full range weigh the same
    r = reward(d_center**2, float(np.sum((q_max - q_min) ** 2)), 0.5, a, b)
    assert 0.5 / (1 + a * d_center**2) == pytest.approx(0.5 / (1 + b * 9.0))
    assert r == pytest.approx(1 / 3)


def test_bad_reward_inputs() -> None:
    with pytest.raises(LearningError, match=r"gamma must be finite and in \[0, 1\]"):
        reward(0.0, 0.0, 1.5, 1.0, 1.0)
    with pytest.raises(LearningError, match=r"a must be finite and > 0"):
        reward(0.0, 0.0, 0.5, 0.0, 1.0)
    with pytest.raises(LearningError, match="must be >= 0"):
        reward(-1.0, 0.0, 0.5, 1.0, 1.0)
    with pytest.raises(LearningError, match=r"d_center must be finite and > 0"):
        auto_scales([0.0], [1.0], 0.0)
    with pytest.raises(LearningError, match="q_max >= q_min"):
        auto_scales([1.0], [0.0], 0.1)
    with pytest.raises(LearningError, match="non-finite"):
        auto_scales([-np.inf], [1.0], 0.1)
