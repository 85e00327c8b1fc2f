"""The analytic reference controller (Eqs. 8-19): Jacobians by finite differences, Eq. 9 by two routes,
null-space properties, λ, and a kinematic closed loop on G1."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from tasks.kinematic import CoGTask, FootContactTask, PostureTask
from wbc.balance import SupportPolygon, blend_lambda
from wbc.errors import ConfigError
from wbc.reference import (
    AnalyticConfig,
    AnalyticController,
    Reference,
    SupportBasis,
    cog_jacobian_base,
    cog_jacobian_eq9,
    pinv,
)
from wbc.state import KinematicState

EPS = 1e-6


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-12))


def _configs(robot, n=5, seed=11):
    rng = np.random.default_rng(seed)
    return [robot.random_configuration(rng) for _ in range(n)]


def _fd_manifold(robot, q, fun):
    """Central differences of fun(q) along every tangent direction, stepping with pinocchio.integrate."""
    cols = []
    for i in range(robot.nv):
        dv = np.zeros(robot.nv)
        dv[i] = EPS
        plus, minus = fun(pin.integrate(robot.model, q, dv)), fun(pin.integrate(robot.model, q, -dv))
        cols.append((plus - minus) / (2 * EPS))
    return np.stack(cols, axis=1)


def test_frame_jacobians_by_finite_differences(robot):
    state = KinematicState(robot)
    for q in _configs(robot):
        for side in ("left", "right"):
            fid = robot.sole_frame_id[side]
            state.update(q)
            J = state.J_frame(fid).copy()
            R0 = state.T_world_sole(side).rotation.copy()

            def pos(qq, fid=fid):
                state.update(qq)
                return state.T_world_frame(fid).translation.copy()

            def rot(qq, fid=fid, R0=R0):
                state.update(qq)
                return pin.log3(state.T_world_frame(fid).rotation @ R0.T)  # world-axes rotation

            assert _rel(J[:3], _fd_manifold(robot, q, pos)) < 1e-6
            assert _rel(J[3:], _fd_manifold(robot, q, rot)) < 1e-6


def test_task_jacobians_by_finite_differences(robot):
    """ė = J v for the CoG, contact (log6 pose error) and posture tasks, stepping on the manifold."""
    state = KinematicState(robot)
    cog, foot, posture = CoGTask(), FootContactTask(robot, "left", log_jacobian=True), PostureTask(robot)
    rng = np.random.default_rng(2)
    for q in _configs(robot):
        state.update(pin.integrate(robot.model, q, 0.05 * rng.normal(size=robot.nv)))
        foot.hold(state)  # a target near q, so the log6 error is not zero
        cog.set_target(state.p_world_com + 0.01)
        posture.set_target(q[7:] + 0.1)
        for task in (cog, foot, posture):
            state.update(q)
            J = task.jacobian(state).copy()

            def err(qq, task=task):
                state.update(qq)
                return task.error(state).copy()

            assert _rel(J, _fd_manifold(robot, q, err)) < 1e-6, task.name


@pytest.mark.parametrize("axes", [(0, 1), (0, 2), (2,), (0, 1, 2)])
def test_cog_task_rows_and_columns(robot, axes):
    """A CoG task on some axes and joints (Eq. 14's upper-body CoG): its rows are J_com's rows on those axes,
    its columns J_com's on those joints and exactly 0 elsewhere; e and ė on the same axes."""
    state = KinematicState(robot)
    state.update(_configs(robot, 1, seed=5)[0])
    joints = np.arange(robot.nj)[robot.nj // 2 :]
    full, part = CoGTask(axes=axes), CoGTask(axes=axes, joints=joints)
    for task in (full, part):
        task.set_target(np.array([0.1, -0.2, 0.5]), np.array([0.01, 0.02, 0.03]))
    ax = list(axes)
    np.testing.assert_array_equal(full.jacobian(state), state.J_com[ax])
    J = part.jacobian(state)
    np.testing.assert_array_equal(J[:, 6 + joints], state.J_com[ax][:, 6 + joints])
    others = np.setdiff1d(np.arange(robot.nv), 6 + joints)
    assert not J[:, others].any() and J[:, 6 + joints].any()
    for task in (full, part):
        A, b = task.residual(state)
        assert A.shape == (len(ax), robot.nv)
        e = (state.p_world_com - [0.1, -0.2, 0.5])[ax]
        np.testing.assert_allclose(b, np.array([0.01, 0.02, 0.03])[ax] - task.gain * e, rtol=0, atol=1e-15)


def test_cog_jacobian_base_coordinates_eq8(robot):
    """⁰J_CoG: the CoG in base coordinates differentiated over the joint angles (base fixed)."""
    state = KinematicState(robot)
    for q in _configs(robot):
        state.update(q)
        J = cog_jacobian_base(state).copy()

        def x0(qq):
            state.update(qq)
            return state.R_world_base.T @ (state.p_world_com - state.p_world_base)

        fd = np.stack([(x0(q + EPS * e) - x0(q - EPS * e)) / (2 * EPS) for e in np.eye(robot.nq)[7:]], axis=1)
        assert _rel(J, fd) < 1e-6


def _fixed_foot_cog(robot, state, q, theta, side):
    """World CoG with joint angles theta and the base placed so the `side` sole keeps its pose at q."""
    state.update(q)
    T_sole = pin.SE3(state.T_world_sole(side))
    qq = q.copy()
    qq[7:] = theta
    state.update(qq)
    T_base_sole = state.data.oMi[1].actInv(state.T_world_sole(side))
    T_base = T_sole * T_base_sole.inverse()
    qq[:7] = pin.SE3ToXYZQUAT(T_base)
    state.update(qq)
    return state.p_world_com.copy()


@pytest.mark.parametrize("side", ["left", "right"])
def test_cog_jacobian_eq9_by_finite_differences(robot, side):
    state = KinematicState(robot)
    for q in _configs(robot):
        state.update(q)
        J = cog_jacobian_eq9(state, side)
        fd = np.stack(
            [
                (
                    _fixed_foot_cog(robot, state, q, q[7:] + EPS * e, side)
                    - _fixed_foot_cog(robot, state, q, q[7:] - EPS * e, side)
                )
                / (2 * EPS)
                for e in np.eye(robot.nj)
            ],
            axis=1,
        )
        assert _rel(J, fd) < 1e-6


@pytest.mark.parametrize("side", ["left", "right"])
def test_eq9_equals_free_flyer_route(robot, side):
    """Eq. 9 = the free-flyer CoG Jacobian restricted to velocities that keep the foot still (< 1e-8)."""
    state = KinematicState(robot)
    foot = FootContactTask(robot, side, gain=0.0)
    for q in _configs(robot, n=10, seed=4):
        state.update(q)
        foot.hold(state)
        basis = SupportBasis.compute(state, foot)
        np.testing.assert_allclose(state.J_com @ basis.S, cog_jacobian_eq9(state, side), atol=1e-8, rtol=0)
        # and the foot indeed does not move: its world Jacobian times S is zero
        fid = robot.sole_frame_id[side]
        np.testing.assert_allclose(state.J_frame(fid) @ basis.S, 0.0, atol=1e-10)


def test_null_space_properties(robot):
    """N = I − J⁺J is symmetric, idempotent (< 1e-10), 0 <= diag(N) <= 1 (Eqs. 17-18)."""
    state = KinematicState(robot)
    for q in _configs(robot, n=5, seed=9):
        state.update(q)
        J_U = cog_jacobian_eq9(state, "left")[:, robot.indices(robot.config.upper_body)]
        N = np.eye(J_U.shape[1]) - pinv(J_U) @ J_U
        assert np.abs(N - N.T).max() < 1e-10
        assert np.abs(N @ N - N).max() < 1e-10
        d = np.diag(N)
        assert (d >= -1e-12).all() and (d <= 1 + 1e-12).all()
        assert np.abs(J_U @ N).max() < 1e-10


def test_lambda_eq16():
    poly = SupportPolygon.from_points(np.array([[-0.1, -0.15], [0.1, -0.15], [0.1, 0.15], [-0.1, 0.15]]))
    d_c = poly.distance(poly.centre)
    assert d_c == pytest.approx(0.1)
    d_min = 0.02
    assert blend_lambda(poly.distance(poly.centre), d_c, d_min) == 0.0
    assert blend_lambda(d_min, d_c, d_min) == 1.0
    assert blend_lambda(0.005, d_c, d_min) == 1.0
    assert blend_lambda(-0.05, d_c, d_min) == 1.0  # outside the polygon
    rng = np.random.default_rng(0)
    lams = [blend_lambda(poly.distance(x), d_c, d_min) for x in rng.uniform(-0.2, 0.2, size=(500, 2))]
    assert min(lams) >= 0.0 and max(lams) <= 1.0
    assert blend_lambda(0.06, d_c, d_min) == pytest.approx((0.1 - 0.06) / (0.1 - 0.02))


def _wave(robot, t, amp=0.5, f=0.5):
    th = robot.q_nominal[7:].copy()
    thd = np.zeros(robot.nj)
    arms = robot.indices([j for j in robot.joint_names if "shoulder" in j or "elbow" in j])
    th[arms] += amp * np.sin(2 * np.pi * f * t)
    thd[arms] = amp * 2 * np.pi * f * np.cos(2 * np.pi * f * t)
    return th, thd


def _closed_loop(robot, config, seconds=2.0, lam=None, dt=0.002):
    ctrl = AnalyticController(robot, config)
    state = KinematicState(robot)
    q = robot.q_nominal.copy()
    state.update(q)
    feet0 = {s: state.T_world_sole(s).translation.copy() for s in ("left", "right")}
    log = {"cog_err": [], "drift": [], "theta": [], "induced": []}
    for k in range(int(seconds / dt)):
        th, thd = _wave(robot, k * dt)
        v = ctrl.step(state, Reference(theta_K=th, theta_dot_K=thd, lam=lam))
        # CoG velocity induced by the upper body's imitation term N_λ θ̇_K (Eq. 14)
        U = ctrl.idx_upper
        _, theta_dot_K = ctrl.posture.residual(state)
        J_U = cog_jacobian_eq9(state, "left")[:, U]
        N = np.eye(len(U)) - pinv(J_U) @ J_U
        lam_n = ctrl.info["lambda_n"]
        N_lam = (1 - lam_n) * np.eye(len(U)) + lam_n * N
        log["induced"].append(np.linalg.norm(J_U @ N_lam @ theta_dot_K[U]))
        q = robot.integrate(q, v, dt)
        state.update(q)
        log["cog_err"].append(np.linalg.norm(state.p_world_com - ctrl.cog.p_des))
        log["drift"].append(max(np.linalg.norm(state.T_world_sole(s).translation - feet0[s]) for s in feet0))
        log["theta"].append(q[7:].copy())
    return {k: np.asarray(v) for k, v in log.items()}


@pytest.mark.parametrize("mode", ["eq15", "eq19", "eq13"])
def test_kinematic_closed_loop_feet_and_cog(robot, mode):
    seconds = 2.0
    log = _closed_loop(robot, AnalyticConfig(mode=mode), seconds=seconds)
    assert log["drift"].max() / seconds < 1e-6  # support feet drift per simulated second [m/s]
    assert np.sqrt(np.mean(log["cog_err"] ** 2)) < 1e-4  # CoG follows the desired CoG [m RMS]


def test_eq19_lambda0_is_free_imitation(g1):
    """λ = 0 with Eq. 19: the upper body integrates θ̇ = K(θ_K − θ) + θ̇_K,ref exactly, as free imitation."""
    dt, gain = 0.002, AnalyticConfig().posture_gain
    log = _closed_loop(g1, AnalyticConfig(mode="eq19"), seconds=1.0, lam=0.0)
    U = g1.indices(g1.config.upper_body)
    theta = g1.q_nominal[7:][U].copy()
    free = []
    for k in range(len(log["theta"])):
        th, thd = _wave(g1, k * dt)
        theta = theta + dt * (gain * (th[U] - theta) + thd[U])
        free.append(theta.copy())
    np.testing.assert_allclose(log["theta"][:, U], np.array(free), atol=1e-9)


def test_eq19_lambda1_is_null_space_imitation(g1):
    """λ = 1 with Eq. 19: the upper body's imitation induces no CoG velocity (< 1e-9 m/s)."""
    log = _closed_loop(g1, AnalyticConfig(mode="eq19"), seconds=0.5, lam=1.0)
    assert log["induced"].max() < 1e-9
    log0 = _closed_loop(g1, AnalyticConfig(mode="eq19"), seconds=0.5, lam=0.0)
    assert log0["induced"].max() > 1e-3  # the same motion, imitated freely, does move the CoG


def test_damping_is_reported(g1):
    ctrl = AnalyticController(g1, AnalyticConfig(damping=1e-3))
    state = KinematicState(g1)
    ctrl.step(state, Reference(theta_K=g1.q_nominal[7:]))
    assert ctrl.info["damping"] == 1e-3
    assert AnalyticController(g1).config.damping == 0.0


def test_single_support_swing_leg_follows_theta_K(g1):
    ctrl = AnalyticController(g1)
    state = KinematicState(g1)
    th = g1.q_nominal[7:].copy()
    swing = g1.indices(g1.config.groups["right_leg"])
    th[swing[3]] += 0.3  # right knee
    v = ctrl.step(state, Reference(theta_K=th, support="left"))
    np.testing.assert_allclose(v[6:][swing], ctrl.config.posture_gain * (th - state.q[7:])[swing], atol=1e-12)
    fid = g1.sole_frame_id["left"]
    assert np.abs(state.J_frame(fid) @ v).max() < 1e-9  # the stance foot stays


def test_angular_momentum_rows_by_finite_differences(robot):
    """J v of the angular-momentum task equals Σ_i m_i (c_i − c) × ċ_i + R_i I_i R_iᵀ ω_i over the bodies,
    over M h², with every body's CoM velocity ċ_i and angular velocity ω_i from central differences of its
    placement stepping on the manifold along v (independent of pinocchio's centroidal map)."""
    from tasks.kinematic import AngularMomentumTask

    model = robot.model
    data = model.createData()
    task = AngularMomentumTask(robot)
    state = KinematicState(robot)
    rng = np.random.default_rng(4)
    mass = pin.computeTotalMass(model)

    def bodies(q):
        pin.forwardKinematics(model, data, q)
        out = []
        for i in range(1, model.njoints):
            M, Y = data.oMi[i], model.inertias[i]
            out.append((M.rotation.copy(), M.act(Y.lever).copy(), Y.mass, Y.inertia.copy()))
        return out

    for q in _configs(robot, 3):
        v = rng.normal(size=robot.nv)
        state.update(q)
        Lv = task.jacobian(state) @ v
        b0, bp, bm = (
            bodies(q),
            bodies(pin.integrate(model, q, EPS * v)),
            bodies(pin.integrate(model, q, -EPS * v)),
        )
        c = sum(m * p for _, p, m, _ in b0) / mass
        L = np.zeros(3)
        for (R, p, m, inertia), (Rp, pp, _, _), (Rm, pm, _, _) in zip(b0, bp, bm, strict=True):
            cdot = (pp - pm) / (2 * EPS)
            omega = pin.log3(Rp @ Rm.T) / (2 * EPS)  # world axes
            L += m * np.cross(p - c, cdot) + R @ inertia @ R.T @ omega
        assert _rel(Lv, L / (mass * task.height**2)) < 1e-6
        task.set_target(np.array([1.0, -2.0, 3.0]))
        A, b = task.residual(state)
        assert A.shape == (3, robot.nv)
        np.testing.assert_array_equal(b, [1.0, -2.0, 3.0])
    assert 0.5 < task.height < 1.2  # [m]: the nominal CoG above the soles


def test_the_centroidal_map_leaves_the_state_as_it_was(robot):
    """`KinematicState.A_G` runs pinocchio's centroidal pass on the state's own data: the frame Jacobians, the
    frame placements and the CoG read after it are the ones before it."""
    state = KinematicState(robot)
    state.update(_configs(robot, 1, seed=8)[0])
    fid = robot.sole_frame_id["left"]
    J = pin.getFrameJacobian(state.model, state.data, fid, pin.LOCAL).copy()
    T = state.T_world_frame(fid).homogeneous.copy()
    com = state.p_world_com.copy()
    assert state.A_G.shape == (6, robot.nv)
    np.testing.assert_array_equal(pin.getFrameJacobian(state.model, state.data, fid, pin.LOCAL), J)
    np.testing.assert_array_equal(state.T_world_frame(fid).homogeneous, T)
    np.testing.assert_allclose(state.p_world_com, com, rtol=0, atol=1e-15)


@pytest.mark.parametrize("support", ["double", "left"])
def test_angular_momentum_damping_keeps_balance_first(robot, support):
    """The upper body's angular momentum damped in Eq. 14 (`AnalyticConfig.w_angular_momentum`, at λ = 1): the
    body's centroidal angular momentum below 0.7 of Eq. 14's exact answer for the same upper-body rates (G1, w 30:
    0.55-0.61; TALOS, w 75: 0.18-0.19), while the
    CoG rows and the held soles are met as exactly as without it (balance strictly first); the damping's weight
    is w²·λⁿ's peak, released over `angular_momentum_hold`; w = 0 is Eq. 14."""
    state = KinematicState(robot)
    state.update(robot.q_nominal.copy())
    th = robot.q_nominal[7:].copy()
    thd = np.zeros(robot.nj)
    U = robot.indices(robot.config.upper_body)
    thd[U] = np.where(np.arange(len(U)) % 2, 1.0, -1.0)  # every upper-body joint at 1 rad/s
    w = robot.config.analytic_w_angular_momentum
    assert w > 0.0
    out = {}
    for name, cfg in (("exact", AnalyticConfig(w_angular_momentum=0.0)), ("damped", AnalyticConfig())):
        ctrl = AnalyticController(robot, cfg)
        v = ctrl.step(state, Reference(theta_K=th, theta_dot_K=thd, lam=1.0, support=support))
        J_cog, b_cog = ctrl.cog.residual(state)
        assert np.abs(J_cog @ v - b_cog).max() < 1e-9, name
        stance = ("left", "right") if support == "double" else (support,)
        for side in stance:
            J_F, b_F = ctrl.contacts[side].residual(state)
            assert np.abs(J_F @ v - b_F).max() < 1e-9, (name, side)
        out[name] = (v, ctrl)
    v0, c0 = out["exact"]
    v1, c1 = out["damped"]
    assert c0.info["angular_momentum_damping"] == 0.0
    assert c1.info["angular_momentum_damping"] == pytest.approx(w**2)
    L0, L1 = (np.linalg.norm(state.A_G[3:] @ v) for v in (v0, v1))
    assert L0 > 1e-3 and L1 < 0.7 * L0, (L0, L1)
    # λ back to 0: the damping is released over the hold, not dropped
    c1.step(state, Reference(theta_K=th, theta_dot_K=thd, lam=0.0, support=support))
    hold = c1.config.angular_momentum_hold
    assert c1.info["angular_momentum_damping"] == pytest.approx(w**2 * np.exp(-c1.config.dt / hold))


def test_angular_momentum_damping_options_are_checked():
    for bad in (-1.0, float("nan"), True, "30"):
        with pytest.raises(
            ConfigError, match=r"w_angular_momentum must be a number >= 0 \(or None: the robot's\), got"
        ):
            AnalyticConfig(w_angular_momentum=bad)
    for bad in (0.0, -0.3, float("inf")):
        with pytest.raises(ConfigError, match=r"angular_momentum_hold must be a number > 0 \[s\], got"):
            AnalyticConfig(angular_momentum_hold=bad)
