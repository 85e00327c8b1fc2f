"""PoWER (Kober & Peters 2009): update rule, learning on seeded toy problems, discards, checkpoint/resume."""

from __future__ import annotations

import numpy as np
import pytest

from wbc.errors import LearningError
from wbc.learning import DMP, PoWER, per_dof_sigma

P = 10


def quadratic_bowl(theta_star: np.ndarray, c: float = 4.0):
    """Return function R(theta) = exp(-||theta - theta*||^2 / c) in (0, 1], optimum at theta*."""

    def f(cand: np.ndarray) -> np.ndarray:
        return np.exp(-np.sum((cand - theta_star) ** 2, axis=1) / c)

    return f


def run_toy(seed: int, iters: int = 50, n: int = 10, sigma: float = 0.3, decay: float = 0.97):
    theta_star = np.random.default_rng(1000 + seed).normal(0.0, 0.7, P)
    ret = quadratic_bowl(theta_star)
    opt = PoWER(np.zeros(P), sigma, n_best=10, rng=np.random.default_rng(seed), sigma_decay=decay)
    means = []
    for _ in range(iters):
        cand = opt.ask(n)
        r = ret(cand)
        opt.tell(cand, r)
        means.append(r.mean())
    return np.array(means), opt, theta_star


def test_update_rule_is_return_weighted_mean_of_best() -> None:
    opt = PoWER(np.zeros(2), 1.0, n_best=2, rng=np.random.default_rng(0))
    cand = np.array([[1.0, 0.0], [0.0, 2.0], [5.0, 5.0]])
    opt.tell(cand, np.array([0.5, 0.25, 0.1]))  # the worst (0.1) is not among the 2 best
    np.testing.assert_allclose(opt.theta, (0.5 * cand[0] + 0.25 * cand[1]) / 0.75)
    np.testing.assert_array_equal(opt.best_returns, [0.5, 0.25])
    # the best set persists across iterations: a worse new rollout does not enter it
    theta_before = opt.theta.copy()
    opt.tell(np.array([[9.0, 9.0]]), np.array([0.2]))
    expected = theta_before + (0.5 * (cand[0] - theta_before) + 0.25 * (cand[1] - theta_before)) / 0.75
    np.testing.assert_allclose(opt.theta, expected)
    assert opt.iteration == 2 and opt.n_evaluated == 4


def test_ask_uses_per_parameter_sigma() -> None:
    sigma = np.array([0.0, 0.1, 1.0])
    opt = PoWER(np.array([1.0, 2.0, 3.0]), sigma, rng=np.random.default_rng(3))
    cand = opt.ask(20000)
    assert cand.shape == (20000, 3)
    np.testing.assert_array_equal(cand[:, 0], 1.0)
    np.testing.assert_allclose(cand.std(axis=0), sigma, rtol=0.03)
    np.testing.assert_allclose(cand.mean(axis=0), [1.0, 2.0, 3.0], atol=0.03)


def test_per_dof_sigma_layout_matches_dmp_theta() -> None:
    s = per_dof_sigma([0.1, 0.2], 3)
    np.testing.assert_array_equal(s, [0.1, 0.1, 0.1, 0.2, 0.2, 0.2])


def test_sigma_decay_with_floor() -> None:
    opt = PoWER(np.zeros(2), [1.0, 0.1], rng=np.random.default_rng(0), sigma_decay=0.5, sigma_min=0.05)
    for _ in range(3):
        opt.tell(opt.ask(2), np.ones(2))
    np.testing.assert_allclose(opt.sigma, [0.125, 0.05])


def test_learning_rises_and_reaches_optimum_over_seeds() -> None:
    """Mean return rises for every seed; its seed-average running mean is monotone; theta reaches theta*."""
    curves = []
    for seed in range(8):
        means, opt, theta_star = run_toy(seed)
        curves.append(means)
        assert means[-5:].mean() > means[:5].mean() + 0.3, seed
        err = np.linalg.norm(opt.theta - theta_star)
        assert err < 0.15, (seed, err)  # 10-D, started at distance ~2.2
    avg = np.mean(curves, axis=0)
    running = np.convolve(avg, np.ones(5) / 5, mode="valid")
    print(
        f"seed-averaged mean return: first 5 iters {avg[:5].mean():.3f}, last 5 iters {avg[-5:].mean():.3f}"
    )
    assert np.all(np.diff(running) > 0), np.diff(running)
    assert avg[-5:].mean() > 0.95


def test_dmp_via_point_task() -> None:
    """A 1-DoF DMP (min-jerk 0 -> 1 rad in 1 s) is taught to pass through y(0.5 s) = 0.8 rad."""
    t = np.linspace(0.0, 1.0, 101)
    y = 10 * t**3 - 15 * t**4 + 6 * t**5
    dmp = DMP.fit(t, y, n_basis=10)
    i_via, y_via = 50, 0.8

    def returns(cand: np.ndarray) -> np.ndarray:
        err = np.array([dmp.rollout(0.01, weights=c)[1][i_via, 0] - y_via for c in cand])
        return np.exp(-(err**2) / 0.01)

    opt = PoWER(dmp.theta(), per_dof_sigma([20.0], dmp.n_basis), n_best=8, rng=np.random.default_rng(7))
    err0 = abs(dmp.rollout(0.01)[1][i_via, 0] - y_via)
    for _ in range(40):
        cand = opt.ask(8)
        opt.tell(cand, returns(cand))
    err = abs(dmp.with_theta(opt.theta).rollout(0.01)[1][i_via, 0] - y_via)
    print(f"via-point error: {err0:.3f} rad -> {err:.4f} rad")
    assert err0 > 0.25 and err < 0.02
    h = opt.history["mean_return"]
    assert np.mean(h[-5:]) > np.mean(h[:5])


def test_discarded_rollouts_are_excluded_and_counted() -> None:
    opt = PoWER(np.zeros(3), 1.0, n_best=5, rng=np.random.default_rng(1))
    cand = opt.ask(6)
    returns = np.array([0.2, 0.9, np.nan, 0.3, 0.99, 0.1])  # NaN allowed for a discarded rollout
    valid = np.array([True, False, False, True, False, True])  # the highest returns fell over
    info = opt.tell(cand, returns, valid)
    assert opt.n_discarded == 3 and info["n_discarded"] == 3 and info["n_valid"] == 3
    assert opt.history["n_discarded"] == [3.0]
    np.testing.assert_array_equal(opt.best_returns, [0.3, 0.2, 0.1])
    kept = cand[[3, 0, 5]]
    np.testing.assert_array_equal(opt.best_thetas, kept)
    np.testing.assert_allclose(opt.theta, (0.3 * kept[0] + 0.2 * kept[1] + 0.1 * kept[2]) / 0.6)
    assert info["mean_return"] == pytest.approx(0.2)
    # an iteration where every rollout is discarded leaves theta unchanged
    theta = opt.theta.copy()
    info = opt.tell(opt.ask(4), np.full(4, np.nan), np.zeros(4, dtype=bool))
    np.testing.assert_array_equal(opt.theta, theta)
    assert opt.n_discarded == 7 and opt.n_evaluated == 10 and np.isnan(info["mean_return"])


def _run(opt: PoWER, ret, iters: int, n: int = 6) -> None:
    for it in range(iters):
        cand = opt.ask(n)
        valid = np.ones(n, dtype=bool)
        valid[it % n] = it % 3 != 0  # some discarded rollouts
        opt.tell(cand, ret(cand), valid)


@pytest.mark.parametrize("via_file", [False, True], ids=["in-memory", "json-file"])
def test_checkpoint_resume_is_bit_identical(tmp_path, via_file: bool) -> None:
    theta_star = np.linspace(-1, 1, P)
    ret = quadratic_bowl(theta_star)
    kw = dict(n_best=5, sigma_decay=0.98, sigma_min=0.01)
    full = PoWER(np.zeros(P), 0.3, rng=np.random.default_rng(42), **kw)
    _run(full, ret, 30)

    first = PoWER(np.zeros(P), 0.3, rng=np.random.default_rng(42), **kw)
    _run(first, ret, 12)
    if via_file:
        resumed = PoWER.load(first.save(tmp_path / "power.json"))
    else:
        resumed = PoWER(np.ones(P), 1.0, rng=np.random.default_rng(999))
        resumed.load_state_dict(first.state_dict())
    del first
    assert resumed.iteration == 12
    for it in range(12, 30):  # continue with the same schedule of discards
        cand = resumed.ask(6)
        valid = np.ones(6, dtype=bool)
        valid[it % 6] = it % 3 != 0
        resumed.tell(cand, ret(cand), valid)

    np.testing.assert_array_equal(resumed.theta, full.theta)
    np.testing.assert_array_equal(resumed.sigma, full.sigma)
    np.testing.assert_array_equal(resumed.best_returns, full.best_returns)
    for key, values in full.history.items():
        np.testing.assert_array_equal(resumed.history[key], values)
    assert resumed.n_discarded == full.n_discarded and resumed.n_evaluated == full.n_evaluated
    np.testing.assert_array_equal(resumed.ask(3), full.ask(3))  # RNG streams identical too


def test_state_dict_is_a_copy() -> None:
    opt = PoWER(np.zeros(2), 0.5, rng=np.random.default_rng(0))
    st = opt.state_dict()
    opt.tell(opt.ask(3), np.ones(3))
    assert np.all(st["theta"] == 0.0) and st["iteration"] == 0


def test_same_seed_same_result_different_seed_differs() -> None:
    _, a, _ = run_toy(5, iters=10)
    _, b, _ = run_toy(5, iters=10)
    np.testing.assert_array_equal(a.theta, b.theta)
    opt_c = PoWER(np.zeros(P), 0.3, n_best=10, rng=np.random.default_rng(6), sigma_decay=0.97)
    opt_d = PoWER(np.zeros(P), 0.3, n_best=10, rng=np.random.default_rng(5), sigma_decay=0.97)
    assert not np.array_equal(opt_c.ask(1), opt_d.ask(1))


def test_bad_inputs_raise() -> None:
    with pytest.raises(LearningError, match="rng must be a numpy.random.Generator"):
        PoWER(np.zeros(3), 0.1, rng=None)
    with pytest.raises(LearningError, match=r"sigma has shape \(2,\), expected a scalar or shape \(3,\)"):
        PoWER(np.zeros(3), [0.1, 0.2], rng=np.random.default_rng(0))
    with pytest.raises(LearningError, match="n_best must be an integer >= 1"):
        PoWER(np.zeros(3), 0.1, n_best=0, rng=np.random.default_rng(0))
    with pytest.raises(LearningError, match=r"sigma_decay must be finite and in \(0, 1\]"):
        PoWER(np.zeros(3), 0.1, rng=np.random.default_rng(0), sigma_decay=1.5)
    opt = PoWER(np.zeros(3), 0.1, rng=np.random.default_rng(0))
    cand = opt.ask(4)
    with pytest.raises(LearningError, match=r"returns of valid rollouts must be finite and > 0"):
        opt.tell(cand, np.array([0.1, 0.0, 0.2, 0.3]))
    with pytest.raises(LearningError, match=r"returns has shape \(3,\), expected \(4,\)"):
        opt.tell(cand, np.ones(3))
    with pytest.raises(LearningError, match=r"candidates has shape \(4, 2\), expected \(n, 3\)"):
        opt.tell(cand[:, :2], np.ones(4))
    with pytest.raises(LearningError, match="valid_mask must be a bool array"):
        opt.tell(cand, np.ones(4), [1, 0, 1, 1])
    with pytest.raises(LearningError, match="n .* must be an integer >= 1"):
        opt.ask(0)
    with pytest.raises(LearningError, match="not a PoWER checkpoint"):
        opt.load_state_dict({"theta": [0.0]})
    st = opt.state_dict()
    st["rng_state"] = dict(st["rng_state"], bit_generator="MT19937")
    with pytest.raises(
        LearningError, match="checkpoint RNG is 'MT19937' but this optimiser's rng uses PCG64"
    ):
        opt.load_state_dict(st)
    assert opt.iteration == 0  # a failed load leaves the optimiser untouched
