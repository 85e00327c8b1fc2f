"""Support polygon geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wbc import jit
from wbc.balance import (
    BalanceConfig,
    BalanceReference,
    MeasuredPolygon,
    SupportPolygon,
    ZMPLead,
    blend_lambda,
    convex_hull,
    plan_support,
)
from wbc.balance.polygon import clamp_xy, distance_xy, lambda_tick
from wbc.errors import ConfigError, WbcError


def test_square():
    poly = SupportPolygon.from_points(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(poly.vertices) == 4
    np.testing.assert_allclose(poly.centre, [0.5, 0.5])
    assert poly.distance(np.array([0.5, 0.5])) == pytest.approx(0.5)
    assert poly.distance(np.array([0.1, 0.5])) == pytest.approx(0.1)
    assert poly.distance(np.array([2.0, 0.5])) == pytest.approx(-1.0)
    assert poly.distance(np.array([2.0, 2.0])) == pytest.approx(-np.sqrt(2))


def test_hull_is_counter_clockwise_and_convex():
    rng = np.random.default_rng(0)
    hull = convex_hull(rng.normal(size=(50, 2)))
    e = np.roll(hull, -1, axis=0) - hull
    cross = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
    assert (cross > 0).all()


def test_degenerate_polygon_is_an_error():
    with pytest.raises(WbcError, match="needs 3 non-collinear points"):
        SupportPolygon.from_points(np.array([[0, 0], [1, 0], [0, 0]]))


def test_hull_equals_scipy_and_clamp_and_distance_are_exact():
    """The float-based hull, d(x) and clamp against scipy's hull and the vectorized distances."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(4)
    for _ in range(50):
        pts = rng.normal(size=(8, 2))
        hull = convex_hull(pts)
        ref = pts[ConvexHull(pts).vertices]  # counter-clockwise too
        start = int(np.argmin(np.linalg.norm(ref - hull[0], axis=1)))
        np.testing.assert_array_equal(hull, np.roll(ref, -start, axis=0))
        poly = SupportPolygon(hull)
        xs = rng.normal(size=(20, 2)) * 2.0
        np.testing.assert_allclose([poly.distance(x) for x in xs], poly.distances(xs), atol=1e-15)
        assert poly.centre_depth == pytest.approx(poly.distance(poly.centre))
        for x in xs:
            c = poly.clamp(x, margin=0.05)
            # inside the shrunk polygon (or at x_P when that is empty), on the segment x_P -> x
            assert poly.distance(c) >= 0.05 - 1e-12 or np.allclose(c, poly.centre)
            d, dc = x - poly.centre, c - poly.centre
            assert abs(d[0] * dc[1] - d[1] * dc[0]) < 1e-12
            if poly.distance(x) >= 0.05:
                assert c is x


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_compiled_polygon_kernels_give_the_python_numbers():
    """d(x), the clamp and a tick's λ with its ZMP lead (`lambda_tick`), compiled, equal `SupportPolygon`'s,
    `blend_lambda`'s and `ZMPLead`'s floats exactly, inside and outside random polygons."""
    rng = np.random.default_rng(11)
    for _ in range(40):
        poly = SupportPolygon.from_points(rng.normal(size=(8, 2)) * 0.1)
        rows, segments = poly.kernel_arrays()
        xs = rng.normal(size=(60, 2)) * 0.2
        for x0, x1 in xs.tolist():
            assert distance_xy(x0, x1, rows, segments) == poly.distance((x0, x1))
            for margin in (0.0, 0.01, 0.5):  # (0.5: the shrunk polygon is empty)
                assert clamp_xy(x0, x1, rows, poly.centre, margin) == poly.clamp_xy(x0, x1, margin)
        lead, state = ZMPLead(0.05, 8.0, 0.002), np.zeros(5)
        d_min = 0.02
        for i, z in enumerate(np.cumsum(xs * 0.05, axis=0)):
            if i == 30:
                lead.forget()
                state[:] = 0.0
            d, lam_zmp, lam = lambda_tick(
                z, rows, segments, poly.centre_depth, d_min, 0.05, lead.alpha, 0.002, state
            )
            want_zmp = blend_lambda(poly.distance(z), poly.centre_depth, d_min)
            want = max(want_zmp, blend_lambda(poly.distance(lead.update(z)), poly.centre_depth, d_min))
            assert (d, lam_zmp, lam) == (poly.distance(z), want_zmp, want)
            np.testing.assert_array_equal(state, lead.state)
        assert (
            lambda_tick(z, rows, segments, poly.centre_depth, d_min, 0.0, 0.0, 1.0, state)[1:]
            == (want_zmp,) * 2
        )


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_measured_polygon_compiled_check_keeps_and_rebuilds_as_the_python_one():
    """`MeasuredPolygon.update_sides` with its compiled check and without: the same polygon kept or rebuilt on
    every call, through sensor points jittering below and above `tol`, a ZMP near the edge, NaN points and
    the loaded sides changing."""
    rng = np.random.default_rng(9)
    fast, slow = MeasuredPolygon(), MeasuredPolygon(compiled=False)
    assert (fast.compiled, slow.compiled) == (True, False)
    sole = np.array([[0.1, 0.04, 0.0], [0.1, -0.04, 0.0], [-0.05, 0.04, 0.0], [-0.05, -0.04, 0.0]])
    base = np.stack([sole + (0.0, 0.1, 0.0), sole + (0.0, -0.1, 0.0)])
    rebuilt = 0
    for i in range(3000):
        loaded = [["left", "right"], ["left"], ["right"], []][(i // 300) % 4]
        points = base + rng.normal(size=base.shape) * (1e-4 if i % 5 else 1e-3)
        zmp = None if i % 11 == 0 else rng.normal(size=2) * 0.03 + (0.02, 0.0)
        if i % 97 == 5:  # a NaN point beside others past `tol`: numpy's maximum is NaN, the polygon kept
            points[:, :, :2] += 1e-3
            points[1, 2, 0], zmp = np.nan, None
        before = fast.value
        got, want = fast.update_sides(loaded, points, zmp), slow.update_sides(loaded, points, zmp)
        assert (got is None) == (want is None)
        if got is not None:
            np.testing.assert_array_equal(got.vertices, want.vertices)
            if zmp is not None:  # (the compiled check leaves d(x_ZMP) cached in the polygon)
                assert got.distance(zmp) == want.distance(zmp)
            rebuilt += got is not before
    assert 300 < rebuilt < 2100  # (of 2400 calls with a loaded sole: both kept and rebuilt)


@pytest.mark.skipif(not jit.AVAILABLE, reason="numba is not installed")
def test_compiled_balance_reference_gives_the_python_numbers():
    """`BalanceReference.step` compiled equals its Python path bit for bit: the ZMP P-controller with its speed
    bound, weight shifts onto one foot's polygon, the height regulator and the clamped commanded ZMP."""
    rng = np.random.default_rng(5)
    both = [BalanceReference(BalanceConfig(), compiled=c) for c in (True, False)]
    assert [b.compiled for b in both] == [True, False]
    feet = [SupportPolygon.from_points(rng.normal(size=(6, 2)) * 0.04 + (0.0, y)) for y in (0.1, -0.1)]
    double = SupportPolygon.from_points(np.vstack([f.vertices for f in feet]))
    for b in both:
        b.reset(np.array([0.01, 0.02, 0.68]))
    zmp = np.zeros(2)
    for i in range(3000):
        shift = feet[(i // 500) % 2] if (i // 250) % 3 == 1 else None
        polygon = feet[0] if (i // 100) % 5 == 4 else double  # (a target outside: the clamp, at its speed)
        zmp = zmp + rng.normal(size=2) * 0.004
        for b in both:
            b.height_target = 0.66 + 0.02 * math.sin(i * 0.01)
        out = [b.step(0.002, polygon, zmp, shift) for b in both]
        np.testing.assert_array_equal(out[0][0], out[1][0])
        np.testing.assert_array_equal(out[0][1], out[1][1])
        for name in ("target", "p", "v", "z_cmd"):
            np.testing.assert_array_equal(
                getattr(both[0], name), getattr(both[1], name), err_msg=f"{name} at {i}"
            )


def test_weight_shift_stays_in_the_double_support_before_its_step():
    """plan_support: each planned single support's weight shift covers at most `pre_shift` of the double support
    just before it, never a previous single support or the double support before that (a window reaching back
    over a step once overwrote the previous step's shift with the next stance)."""
    rate = 100.0
    # DS 1 s, left 0.4 s, DS 0.1 s, right 0.4 s, DS 0.1 s, left 0.4 s, DS 0.5 s
    phase = np.r_[np.zeros(100), np.full(40, 1), np.zeros(10), np.full(40, 2), np.zeros(10), np.full(40, 1)]
    phase = np.r_[phase, np.zeros(50)].astype(int)
    for pre in (0.3, 1.6):
        planned, shift = plan_support(phase, rate, 0.25, pre)
        assert np.array_equal(planned, phase)
        n0 = min(int(round(pre * rate)), 100)
        assert np.all(shift[100 - n0 : 100] == 1) and np.all(shift[: 100 - n0] == 0)
        assert np.all(shift[140:150] == 2) and np.all(shift[190:200] == 1)
        assert np.all(shift[planned != 0] == 0) and np.all(shift[230:] == 0)


def test_the_live_plan_equals_the_offline_plan_over_closed_runs():
    """LivePlan fed the phases in pieces (as a stream gives them) plans what `plan_support` and `runs_bounds`
    plan from the whole: random runs of 1-699 samples at 500 Hz, pieces of 1-39 samples, arrays grown from
    100; and a single support is planned once `min_single` of it is known, before it ends."""
    from wbc.balance.support import LivePlan, runs_bounds

    rng = np.random.default_rng(0)
    for _ in range(60):
        runs = [(int(rng.integers(0, 3)), int(rng.integers(1, 700))) for _ in range(12)]
        phase = np.concatenate([np.full(n, c) for c, n in runs])[:3000]
        plan = LivePlan(500.0, 0.5, 0.6, capacity=100)
        i = 0
        while i < len(phase):
            m = int(rng.integers(1, 40))
            plan.extend(phase[i : i + m])
            i += m
        planned, shift = plan_support(phase, 500.0, 0.5, 0.6)
        first, last = runs_bounds(planned)
        single = planned != 0
        assert plan.n == len(phase)
        assert np.array_equal(plan.planned[: plan.n], planned) and np.array_equal(plan.shift[: plan.n], shift)
        assert np.array_equal(plan.first[: plan.n][single], first[single])
        assert np.array_equal(plan.last[: plan.n][single], last[single])
    plan = LivePlan(100.0, 0.5, 0.6)
    plan.extend(np.zeros(100))
    plan.extend(np.full(49, 1))
    assert not plan.planned[: plan.n].any()
    plan.extend(np.full(1, 1))  # 0.5 s of it known: planned, its weight shift before it, its end so far
    assert np.all(plan.planned[100:150] == 1) and np.all(plan.shift[40:100] == 1) and plan.last[100] == 149
    plan.extend(np.full(30, 1))
    assert plan.last[100] == 179 and plan.first[179] == 100


def test_zmp_lead_predicts_a_moving_zmp_and_forgets_at_a_jump():
    """`ZMPLead`: a ZMP moving at a constant rate is predicted τ ahead once the rate filter has settled; a
    resting ZMP is itself; after `forget` the next tick has rate 0 (no spike from the jump between soles);
    bad settings are refused with what was wrong."""
    dt, tau = 0.002, 0.1
    lead = ZMPLead(tau, 10.0, dt)
    p0, v = np.array([0.01, -0.02]), np.array([0.05, -0.03])  # [m], [m/s]
    for k in range(400):
        p = p0 + v * k * dt
        out = lead.update(p)
    np.testing.assert_allclose(out, p + tau * v, atol=1e-12)
    early = ZMPLead(tau, 10.0, dt)
    early.update(p0)
    assert np.linalg.norm(early.update(p0 + v * dt) - (p0 + v * dt)) < 0.2 * tau * np.linalg.norm(v)
    lead.forget()
    np.testing.assert_allclose(lead.update(np.array([0.3, 0.1])), [0.3, 0.1])
    np.testing.assert_allclose(lead.update(np.array([0.3, 0.1])), [0.3, 0.1])
    with pytest.raises(
        ConfigError,
        match=r"^ZMPLead needs lead > 0 \[s\], cutoff > 0 \[Hz\], dt > 0 \[s\]; got 0.0, 10.0, 0.002$",
    ):
        ZMPLead(0.0, 10.0, dt)


def test_lambda_lead_settings_are_checked():
    from wbc.controller import QPConfig
    from wbc.reference import AnalyticConfig

    with pytest.raises(
        ConfigError,
        match=r"^lambda_lead must be a finite number >= 0 \[s\] \(0: λ at the measured ZMP\), got -0.1$",
    ):
        QPConfig(lambda_lead=-0.1)
    with pytest.raises(
        ConfigError, match=r"^lambda_lead_cutoff must be a finite number > 0 \[Hz\], got nan$"
    ):
        AnalyticConfig(lambda_lead_cutoff=float("nan"))
    from wbc.closed_loop import ImitationConfig, make_controller, with_options
    from wbc.model import RobotModel

    assert AnalyticConfig().lambda_lead == 0.1
    robot = RobotModel("talos")
    reactive = make_controller(robot, ImitationConfig(controller="qp"))
    preview = make_controller(
        robot, with_options(ImitationConfig(controller="qp"), {"stepping.balance_plan": "preview"})
    )
    assert reactive.zmp_lead is not None and reactive.zmp_lead.lead == 0.15
    assert preview.zmp_lead is None
