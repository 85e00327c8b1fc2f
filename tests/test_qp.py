"""The QP controller: equivalence with the analytic path, weighted → strict convergence, joint limits,
the placo cross-check, solution checks, the fallback and backend errors."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from tasks.limits import GravityTorqueLimits
from wbc.controller import QPConfig, QPController
from wbc.errors import ConfigError, SolverError
from wbc.qp import check_backend
from wbc.reference import AnalyticConfig, AnalyticController, Reference
from wbc.state import KinematicState

BACKENDS = ["daqp", "proxqp", "osqp"]
SUPPORTS = ["double", "left", "right"]


def _cases(robot, n=10, seed=21):
    """Random configurations with a nearby imitation target and an explicit CoG target."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = robot.random_configuration(rng, margin=0.2)
        out.append((q, q[7:] + 0.05 * rng.normal(size=robot.nj), 0.1 * rng.normal(size=robot.nj)))
    return out


def _ref(state, th, thd, support, lam=None):
    return Reference(
        theta_K=th,
        theta_dot_K=thd,
        support=support,
        p_com_des=state.p_world_com + np.array([0.01, -0.005, 0.002]),
        v_com_des=np.array([0.02, -0.01, 0.0]),
        lam=lam,
    )


TOLERANCE = {"daqp": 1e-11, "proxqp": 1e-11, "osqp": 1e-9}  # OSQP does not converge to 1e-11


def _unconstrained(backend: str = "daqp", **kw) -> QPConfig:
    """Strict, no damping, no limits, the paper's stack (no angular-momentum damping, which the analytic path
    has not); tolerances passed explicitly, tight enough for a 1e-8 comparison."""
    kw.setdefault("w_angular_momentum", 0.0)
    return QPConfig(
        mode="strict",
        damping=0.0,
        joint_limits=False,
        velocity_limits=False,
        backend=backend,
        tolerance=TOLERANCE[backend],
        **kw,
    )


@pytest.mark.parametrize("support", SUPPORTS)
def test_strict_equals_analytic_eq13(robot, support):
    """No inequality: the strict hierarchy (contacts > swing > CoG > posture) is Eq. 13, < 1e-8.

    With the shortcut (the default) the equality-constrained optimum is computed directly for every
    backend; with shortcut=False each backend solves every level itself (OSQP, first order, to ~1e-5)."""
    for q, th, thd in _cases(robot):
        state = KinematicState(robot)
        state.update(q)
        v_a = AnalyticController(robot, AnalyticConfig(mode="eq13")).step(
            state, _ref(state, th, thd, support)
        )
        for backend in BACKENDS:
            for shortcut in (True, False):
                ctrl = QPController(robot, _unconstrained(backend=backend, stack="eq13", shortcut=shortcut))
                v_q = ctrl.step(state, _ref(state, th, thd, support))
                assert not ctrl.info["fallback"], ctrl.info
                tol = 1e-4 if (backend == "osqp" and not shortcut) else 1e-8
                assert np.abs(v_q - v_a).max() < tol, (backend, shortcut)


@pytest.mark.parametrize("lam", [0.0, 1.0])
@pytest.mark.parametrize("support", SUPPORTS)
def test_strict_equals_eq19_at_the_lambda_limits(robot, support, lam):
    """The strict hierarchy equals the paper's Eq. 19 (the analytic path without its angular-momentum damping,
    `w_angular_momentum` 0, which at λ = 1 moved the answer by up to 1 rad/s)."""
    for q, th, thd in _cases(robot, seed=33):
        state = KinematicState(robot)
        state.update(q)
        v_a = AnalyticController(robot, AnalyticConfig(mode="eq19", w_angular_momentum=0.0)).step(
            state, _ref(state, th, thd, support, lam)
        )
        for backend in ("daqp", "proxqp"):
            ctrl = QPController(robot, _unconstrained(backend=backend, shortcut=False))
            v_q = ctrl.step(state, _ref(state, th, thd, support, lam))
            assert np.abs(v_q - v_a).max() < 1e-8, backend
        ctrl = QPController(robot, _unconstrained())
        assert np.abs(ctrl.step(state, _ref(state, th, thd, support, lam)) - v_a).max() < 1e-8


@pytest.mark.parametrize("support", SUPPORTS)
def test_angular_momentum_is_damped_at_the_edge(robot, support):
    """Weighted mode at λ = 1: the λ level damps the body's angular momentum, ω_G = L / (M h²) of the solution
    less than half of what it is without the task, the CoG task's residual no larger; at λ = 0 the task has
    no weight and the solution is the one without it."""
    from tasks.kinematic import AngularMomentumTask

    task = AngularMomentumTask(robot)
    for q, th, thd in _cases(robot, seed=34):
        state = KinematicState(robot)
        state.update(q)
        v, cog = {}, {}
        for w in (0.0, 300.0):
            for lam in (0.0, 1.0):
                ctrl = QPController(
                    robot,
                    QPConfig(w_angular_momentum=w, damping=0.0, joint_limits=False, velocity_limits=False),
                )
                v[w, lam] = ctrl.step(state, _ref(state, th, thd, support, lam))
                assert not ctrl.info["fallback"], ctrl.info
                cog[w, lam] = np.linalg.norm(state.J_com @ v[w, lam] - ctrl.info["v_com_des"])
        assert np.abs(v[300.0, 0.0] - v[0.0, 0.0]).max() < 1e-9
        omega = {w: np.linalg.norm(task.jacobian(state) @ v[w, 1.0]) for w in (0.0, 300.0)}
        assert omega[300.0] < 0.5 * omega[0.0], omega
        assert cog[300.0, 1.0] <= 1.05 * cog[0.0, 1.0] + 1e-4, cog


def test_where_the_angular_momentum_task_is(g1):
    """In the weighted eq19 stack by default; not in the strict hierarchy, the eq13 stack, or under the preview
    plan unless asked for; a weight that is not a number >= 0 is refused."""
    from wbc.closed_loop import ImitationConfig, make_controller, with_options

    assert QPController(g1, QPConfig()).e_angular_momentum is not None
    assert QPController(g1, QPConfig(mode="strict")).e_angular_momentum is None
    assert QPController(g1, QPConfig(stack="eq13")).e_angular_momentum is None
    assert QPController(g1, QPConfig(w_angular_momentum=0.0)).e_angular_momentum is None
    preview = {"stepping.balance_plan": "preview"}
    assert make_controller(g1, ImitationConfig(controller="qp")).e_angular_momentum is not None
    assert (
        make_controller(g1, with_options(ImitationConfig(controller="qp"), preview)).e_angular_momentum
        is None
    )
    asked = with_options(ImitationConfig(controller="qp"), {**preview, "qp.w_angular_momentum": 50.0})
    assert make_controller(g1, asked).e_angular_momentum is not None
    for bad in (-1.0, float("nan"), "300"):
        with pytest.raises(
            ConfigError, match=r"w_angular_momentum must be a number >= 0 \(or None: the default\), got"
        ):
            QPConfig(w_angular_momentum=bad)


def test_swing_height_yields_by_its_own_lambda(robot):
    """A reactive swing's height above the clearance yields by 1 − λⁿ (Eq. 16, low-passed); with
    `swing_yield_d_min` its λ reaches 1 that far from the stance sole's edge instead of at `d_min`: with the
    measured ZMP 15 mm from the edge, 2 cm (d_min) holds the sole at the clearance, 1 cm lets it rise by the
    share λ predicts; None takes the robot's TOML value (TALOS 1.5 cm, the G1 none: d_min). A value that is not a
    number >= 0 is refused."""
    state = KinematicState(robot)
    state.update(robot.q_nominal)
    clearance, human = 0.07, 0.30
    rises = {}
    for d_min in (0.02, 0.01, None):
        ctrl = QPController(robot, QPConfig(swing_yield_d_min=d_min))
        polygon = ctrl.polygon(state, "left")
        depth = polygon.centre_depth
        zmp = polygon.centre + np.array([0.0, -(depth - 0.015)])  # towards the inner (right) edge
        d = polygon.distance(zmp)
        assert d == pytest.approx(0.015, abs=5e-4)
        th = robot.q_nominal[7:].copy()
        ref = Reference(theta_K=th, support="left", zmp=zmp, swing_height=clearance, swing_human=human)
        for _ in range(400):  # (a state held still: the share's low-pass settles, 0.8 s over its 0.15 s)
            ctrl.step(state, ref)
            assert not ctrl.info["fallback"]
        z = ctrl.swing_foot["right"].T_des.translation[2]
        rises[d_min] = (z - clearance) / (human - clearance)
        own = robot.config.swing_yield_d_min if d_min is None else d_min
        lam = 1.0 if own is None or d <= own else (depth - d) / (depth - own)
        assert rises[d_min] == pytest.approx(1.0 - lam**ctrl.config.n, abs=0.01), (d_min, rises)
    assert rises[0.02] < 0.01 < 0.2 < rises[0.01], rises
    for bad in (-0.01, float("nan"), "0.01"):
        with pytest.raises(
            ConfigError, match=r"swing_yield_d_min must be a number >= 0 \[m\] \(or None: d_min\), got"
        ):
            QPConfig(swing_yield_d_min=bad)


def test_weighted_converges_to_strict(g1):
    """Error × weight ratio (Hessian) roughly constant over ratios 1e2, 1e4, 1e6."""
    state = KinematicState(g1)
    products = []
    for q, th, thd in _cases(g1, n=3, seed=5):
        state.update(q)
        strict = QPController(g1, _unconstrained(stack="eq13")).step(state, _ref(state, th, thd, "double"))
        row = []
        for ratio in (1e2, 1e4, 1e6):
            cfg = QPConfig(
                mode="weighted",
                damping=0.0,
                joint_limits=False,
                velocity_limits=False,
                w_upper=0.0,
                w_angular_momentum=0.0,
                w_balance=np.sqrt(ratio),
                w_posture=1.0,
            )
            weighted = QPController(g1, cfg).step(state, _ref(state, th, thd, "double"))
            row.append(np.abs(weighted - strict).max() * ratio)
        products.append(row)
    for row in products:
        assert max(row) / min(row) < 3.0, row
        assert row[0] > 1e-6  # the weighted solution does differ at finite ratios


def _elbow_run(robot, ctrl, seconds=10.0, dt=0.002):
    """Kinematic rollout with the arms waving and the elbow target swinging beyond its limit."""
    state = KinematicState(robot)
    q = robot.q_nominal.copy()
    state.update(q)
    elbows = robot.indices(["left_elbow_joint", "right_elbow_joint"])
    shoulders = robot.indices(["left_shoulder_pitch_joint", "right_shoulder_pitch_joint"])
    worst_pos, worst_vel, beyond = 0.0, 0.0, 0
    for k in range(int(seconds / dt)):
        t = k * dt
        th = robot.q_nominal[7:].copy()
        thd = np.zeros(robot.nj)
        th[elbows] = 0.3 + 1.5 * np.sin(2 * np.pi * 0.5 * t)  # reaches -1.2 rad, limit -1.047
        thd[elbows] = 1.5 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
        th[shoulders] = -0.4 * np.sin(2 * np.pi * 0.6 * t)
        beyond += bool(np.any(th < robot.q_lower) or np.any(th > robot.q_upper))
        v = ctrl.step(state, Reference(theta_K=th, theta_dot_K=thd))
        theta_dot = v[6:]
        worst_vel = max(worst_vel, float(np.max(np.abs(theta_dot) - robot.v_max)))
        q = robot.integrate(q, v, dt)
        state.update(q)
        worst_pos = max(worst_pos, float(np.max(robot.q_lower - q[7:])), float(np.max(q[7:] - robot.q_upper)))
        if isinstance(ctrl, QPController):
            assert not ctrl.info["fallback"], ctrl.info
            info = ctrl.solver.info
            assert info.max_bound_violation <= 1e-9 and info.max_eq_residual <= 1e-9
    return worst_pos, worst_vel, beyond


@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_qp_keeps_joint_limits_where_the_analytic_path_does_not(g1, mode):
    worst_pos, worst_vel, beyond = _elbow_run(g1, QPController(g1, QPConfig(mode=mode)))
    assert beyond > 0.05 * 5000  # the reference is beyond the limit in a good share of the ticks
    assert worst_pos <= 1e-9 and worst_vel <= 1e-9
    if mode == "weighted":
        a_pos, _, _ = _elbow_run(g1, AnalyticController(g1, AnalyticConfig(mode="eq13")))
        assert a_pos > 0.05  # the pseudoinverse follows θ_K through the limit


@pytest.mark.parametrize("backend", ["proxqp", "osqp"])
def test_backends_keep_limits(g1, backend):
    worst_pos, worst_vel, _ = _elbow_run(g1, QPController(g1, QPConfig(backend=backend)), seconds=2.0)
    assert worst_pos <= 1e-9 and worst_vel <= 1e-9


def test_placo_backend_matches_ours(g1):
    """The same weighted stack (CoG, posture, hard feet, joint limits, damping) solved by placo, < 1e-6,
    over one 2-s period of the workload's elbow swing (0.5 Hz, through the elbow limit)."""
    cfg = dict(mode="weighted", stack="eq13", damping=1e-6, posture_gain=1 / 0.002, cog_gain=1 / 0.002)
    ours, theirs = QPController(g1, QPConfig(**cfg)), QPController(g1, QPConfig(backend="placo", **cfg))
    state = KinematicState(g1)
    q = g1.q_nominal.copy()
    worst = 0.0
    elbows = g1.indices(["left_elbow_joint", "right_elbow_joint"])
    limited = 0
    state.update(q)
    p_com_des = state.p_world_com + np.array([0.0, 0.01, -0.01])  # a fixed target, as in the workload
    for k in range(1000):
        state.update(q)
        th = g1.q_nominal[7:].copy()
        th[elbows] = 0.3 + 1.5 * np.sin(2 * np.pi * 0.5 * k * 0.002 - 1.2)  # through the elbow limit
        ref = Reference(theta_K=th, lam=0.0, p_com_des=p_com_des)
        v_ours, v_theirs = ours.step(state, ref), theirs.step(state, ref)
        assert not ours.info["fallback"] and not theirs.info["fallback"]
        limited += (ours.solver.info.backend_calls + ours.solver.info.active_set_hits) > 0
        worst = max(worst, float(np.abs(v_ours - v_theirs).max()))
        q = g1.integrate(q, v_ours, 0.002)
    assert limited > 50  # the comparison covers ticks with an active limit
    assert worst < 1e-6


def test_fallback_on_infeasible_qp(g1, caplog):
    """A CoG-in-polygon margin no CoG can meet: the QP is infeasible; the step holds, finite and bounded."""
    ctrl = QPController(g1, QPConfig(cog_in_polygon=True, cog_margin=5.0))
    state = KinematicState(g1)
    with caplog.at_level(logging.WARNING, logger="wbc.controller"):
        for _ in range(3):
            v = ctrl.step(state, Reference(theta_K=g1.q_nominal[7:]))
            assert np.all(np.isfinite(v)) and np.abs(v).max() <= 1e-12
    assert ctrl.fallback_count == 3
    assert sum("fell back" in r.message for r in caplog.records) == 1  # logged once per episode
    assert "daqp failed" in ctrl.info["reason"]


def test_fallback_on_non_finite_state(g1):
    ctrl = QPController(g1)
    state = KinematicState(g1)
    q = g1.q_nominal.copy()
    q[10] = np.nan
    state.q = q
    v = ctrl.step(state, Reference(theta_K=g1.q_nominal[7:]))
    assert np.all(v == 0.0) and ctrl.fallback_count == 1
    assert "not finite" in ctrl.info["reason"]


def test_unknown_backend_lists_the_valid_ones():
    with pytest.raises(
        SolverError, match=r"unknown QP backend 'cvxopt'; valid backends: daqp, proxqp, osqp, placo"
    ):
        check_backend("cvxopt")


def test_uninstalled_backend_is_a_clear_error(monkeypatch):
    monkeypatch.setattr("wbc.qp.available_backends", lambda: ["daqp"])
    with pytest.raises(SolverError, match=r"QP backend 'osqp' is not installed; installed backends: daqp"):
        check_backend("osqp")


def test_placo_has_no_strict_mode():
    with pytest.raises(ConfigError, match="placo backend has no strict priorities"):
        QPConfig(backend="placo", mode="strict")


def test_bound_active_set_is_exact():
    """The bound active set gives DAQP's optimum on random QPs with equalities and active bounds."""
    import daqp

    from wbc.qp import _box_active_set, _kkt

    rng = np.random.default_rng(8)
    solved = 0
    for _ in range(200):
        n, m = 12, 3
        M = rng.normal(size=(n, n))
        H = M @ M.T + 0.1 * np.eye(n)
        f = rng.normal(size=n) * 5
        E, e = rng.normal(size=(m, n)), rng.normal(size=m)
        lb, ub = -np.ones(n), np.ones(n)
        x0 = _kkt(H, f, E, e)
        x = _box_active_set(H, f, E, e, lb, ub, x0, 1e-12)
        ref, _, flag, _ = daqp.solve(
            H,
            f,
            E,
            np.r_[ub, e],
            np.r_[lb, e],
            np.r_[np.zeros(n, dtype=np.int32), np.full(m, 5, dtype=np.int32)],
        )
        if flag < 1:
            continue  # infeasible draw
        if x is None:
            continue  # not converged within its iteration budget: the solver falls back to the backend
        solved += 1
        assert np.abs(x - ref).max() < 1e-8
        assert (x >= lb - 1e-12).all() and (x <= ub + 1e-12).all()
        assert np.abs(E @ x - e).max() < 1e-10
    assert solved > 100


@pytest.mark.parametrize("mode", ["weighted", "strict"])
def test_compiled_path_equals_python_path(g1, mode):
    """wbc.fastqp (main contact eliminated, bound active set, strict levels held) gives the Python path's
    optimum (< 1e-9 weighted, < 1e-8 strict): over a double-support rollout with the elbow limit active, and at random
    configurations in single support; nearly every tick stays on the compiled path (a QP its active set
    cannot settle goes through the Python path and the backend)."""
    fast, slow = QPController(g1, QPConfig(mode=mode)), QPController(g1, QPConfig(mode=mode))
    slow.solver.compiled = False
    state = KinematicState(g1)
    q = g1.q_nominal.copy()
    elbows = g1.indices(["left_elbow_joint", "right_elbow_joint"])
    worst, limited, compiled, ticks = 0.0, 0, 0, 0

    def compare(ref):
        nonlocal worst, limited, compiled, ticks
        v_fast, v_slow = fast.step(state, ref), slow.step(state, ref)
        assert not slow.solver.info.compiled
        compiled += fast.solver.info.compiled
        ticks += 1
        assert not fast.info["fallback"] and not slow.info["fallback"]
        limited += fast.solver.info.active_set_hits > 0
        worst = max(worst, float(np.abs(v_fast - v_slow).max()))
        return v_fast

    for k in range(1000):
        state.update(q)
        th = g1.q_nominal[7:].copy()
        th[elbows] = 0.3 + 1.7 * np.sin(2 * np.pi * 0.5 * k * 0.002 - 1.2)
        q = g1.integrate(q, compare(Reference(theta_K=th, support="double")), 0.002)
    for support in ("left", "right"):
        for q_case, th, thd in _cases(g1, n=10, seed=4):
            state.update(q_case)
            compare(_ref(state, th, thd, support))
    assert limited > 100, limited  # the comparison covers QPs with an active bound
    assert compiled >= 0.95 * ticks, (compiled, ticks)
    # strict: the upper levels' 1e-12 regularization acts in θ̇ here and in v there
    assert worst < (1e-9 if mode == "weighted" else 1e-8), worst


def test_compiled_qp_is_exact_on_random_problems():
    """fastqp.solve against DAQP on the same QP over v (main contact as equality rows), random problems."""
    import daqp

    from wbc import fastqp

    rng = np.random.default_rng(3)
    nv, nj = 14, 8
    statuses: set[int] = set()
    all_status: list[int] = []
    for _ in range(200):
        M, r = rng.normal(size=(4, nv)), rng.normal(size=4) * 3
        d = np.r_[np.full(6, 1e-6), rng.uniform(0.5, 2.0, nj)]
        fd = rng.normal(size=nv)
        J0 = rng.normal(size=(6, nv))
        J0[:, :6] += 3 * np.eye(6)  # an invertible base block, as a frame Jacobian's
        e0 = rng.normal(size=6)
        E, e = rng.normal(size=(2, nv)), rng.normal(size=2)
        lb, ub = -np.ones(nj), np.ones(nj)
        v = np.empty(nv)
        status, _, eq_res, viol = fastqp.solve(
            M, r, d, fd, J0, e0, E, e, lb, ub, np.zeros(nj, dtype=bool), np.zeros(nj), 0.0, 1e-12, 20, v
        )
        statuses.add(int(status))
        all_status.append(int(status))
        H = M.T @ M + np.diag(d)
        f = fd - M.T @ r
        A = np.vstack([J0, E])
        big = np.full(6, 1e20)
        ref, _, flag, _ = daqp.solve(
            H,
            f,
            A,
            np.r_[big, ub, e0, e],
            np.r_[-big, lb, e0, e],
            np.r_[np.zeros(nv, dtype=np.int32), np.full(8, 5, dtype=np.int32)],
            primal_tol=1e-12,
            dual_tol=1e-12,
        )
        assert flag >= 1
        if status < 0:  # not settled (the caller then solves it another way)
            continue
        assert np.abs(v - ref).max() < 1e-8
        assert np.abs(A @ v - np.r_[e0, e]).max() < 1e-10
        assert eq_res == pytest.approx(np.abs(A @ v - np.r_[e0, e]).max(), abs=1e-12)  # as reported
        assert viol == pytest.approx(max(0.0, (lb - v[6:]).max(), (v[6:] - ub).max()), abs=1e-12)
        assert np.all(v[6:] >= lb - 1e-12) and np.all(v[6:] <= ub + 1e-12)
    assert {0, 1} <= statuses  # both the equality-only optimum and the active set were exercised
    assert sum(s_ < 0 for s_ in all_status) <= 2, sorted(all_status)


def _minus_dots(s: float, xs, ys) -> float:
    """s − Σ xᵢ yᵢ, one product at a time in order."""
    for x, y in zip(xs, ys, strict=True):
        s -= x * y
    return s


def _cholesky_textbook(S: np.ndarray, rel: float, divide: bool) -> np.ndarray | None:
    """The lower Cholesky factor of S one sum at a time, None if a pivot is not above rel · max diag S; below
    the diagonal a division by the pivot (`divide`) or a product with its inverse, as the kernel has them."""
    n = S.shape[0]
    L = np.zeros((n, n))
    top = max([0.0, *np.diag(S)])
    for j in range(n):
        d = _minus_dots(S[j, j], L[j, :j], L[j, :j])
        if not d > rel * top:
            return None
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            s = _minus_dots(S[i, j], L[i, :j], L[j, :j])
            L[i, j] = s / L[j, j] if divide else s * (1.0 / L[j, j])
    return L


def _kkt_cholesky_textbook(K, rhs, nf, m, sol) -> bool:
    """`fastqp._eq_solve_chol` as the textbook writes it, one sum at a time (the reference that its
    four-at-a-time sums must give bit for bit)."""
    L = _cholesky_textbook(K[:nf, :nf], 1e-7, divide=False)
    if L is None:
        return False
    Y = np.empty((nf, m + 1))  # L⁻¹ [Eᵀ, rhs_x]
    for c in range(m + 1):
        for i in range(nf):
            Y[i, c] = _minus_dots(rhs[i] if c == m else K[nf + c, i], L[i, :i], Y[:i, c]) / L[i, i]
    if m > 0:
        S = np.array([[-_minus_dots(0.0, Y[:, a], Y[:, b]) for b in range(m)] for a in range(m)])
        t = np.array([-_minus_dots(0.0, Y[:, a], Y[:, m]) - rhs[nf + a] for a in range(m)])
        Ls = _cholesky_textbook(S, 1e-10, divide=True)
        if Ls is None:
            return False
        nu = np.empty(m)
        for i in range(m):
            nu[i] = _minus_dots(t[i], Ls[i, :i], nu[:i]) / Ls[i, i]
        for i in range(m - 1, -1, -1):
            nu[i] = _minus_dots(nu[i], Ls[i + 1 :, i], nu[i + 1 :]) / Ls[i, i]
        sol[nf:] = nu
        Y[:, m] = [_minus_dots(Y[i, m], Y[i, :m], nu) for i in range(nf)]
    for i in range(nf - 1, -1, -1):
        sol[i] = _minus_dots(Y[i, m], L[i + 1 :, i], sol[i + 1 : nf]) / L[i, i]
    residual = [abs(-_minus_dots(-rhs[i], -K[i], sol)) for i in range(nf + m)]
    if any(np.isnan(residual)):  # (a NaN residual refuses: the LU decides)
        return False
    return max(residual) <= 1e-11 * max([1.0, *np.abs(rhs)])


def test_the_kkt_cholesky_is_the_textbook_loops_bit_for_bit():
    """`fastqp._eq_solve_chol` against the same algorithm one sum at a time in Python, on random KKT systems of
    every size up to the tick's (29 free rates, up to 12 equalities, 4 and not 4 dividing them): the same
    accept/refuse, the same solution to the bit, dependent equalities and a NaN right-hand side included."""
    from wbc import fastqp

    rng = np.random.default_rng(11)
    accepted = 0
    for trial in range(400):
        nf, m = int(rng.integers(1, 32)), int(rng.integers(0, 13))
        A = rng.normal(size=(nf + 3, nf)) * rng.uniform(0.01, 100.0)
        H = A.T @ A + np.diag(rng.uniform(0.0, 1.0, nf)) * (trial % 3)
        H = 0.5 * (H + H.T)
        E = rng.normal(size=(m, nf))
        if trial % 7 == 0 and m > 1:
            E[1] = E[0]
        K = np.zeros((nf + m, nf + m))
        K[:nf, :nf], K[nf:, :nf], K[:nf, nf:] = H, E, E.T
        rhs = rng.normal(size=nf + m)
        if trial % 11 == 0:
            rhs[rng.integers(nf + m)] = np.nan
        want, got = np.full(nf + m, 7.0), np.full(nf + m, 7.0)
        ok = _kkt_cholesky_textbook(K, rhs, nf, m, want)
        assert fastqp._eq_solve_chol(K, rhs, nf, m, got) == ok, (nf, m)
        if ok:
            np.testing.assert_array_equal(got, want)
            accepted += 1
    assert accepted > 150, accepted


def test_compiled_regularized_level_equals_its_kkt_solution():
    """A strict upper level (rank-deficient rows + 1e-12 regularization, equalities, no diagonal term) solved
    in the range of its rows and equalities is the least-norm optimum of the level, with the main contact
    eliminated or not."""
    from wbc import fastqp

    rng = np.random.default_rng(11)
    nv, nj = 20, 14
    for eliminate in (True, False):
        for _ in range(50):
            k, m = 3, 4
            M, r = rng.normal(size=(k, nv)), rng.normal(size=k)
            E, e = rng.normal(size=(m, nv)), rng.normal(size=m)
            J0, e0 = np.zeros((0, nv)), np.zeros(0)
            if eliminate:
                J0 = rng.normal(size=(6, nv))
                J0[:, :6] += 3 * np.eye(6)
                e0 = rng.normal(size=6)
            zeros = np.zeros(nv)
            big = np.full(nj, 1e6)  # no bound active: the range-space solve is taken
            v = np.empty(nv)
            status, _, eq_res, _ = fastqp.solve(
                M,
                r,
                zeros,
                zeros,
                J0,
                e0,
                E,
                e,
                -big,
                big,
                np.zeros(nj, dtype=bool),
                np.zeros(nj),
                1e-12,
                1e-9,
                30,
                v,
            )
            assert status == 0 and eq_res < 1e-9
            # reference: the same level written over v, with v_base eliminated exactly as the kernel does
            A = np.vstack([J0, E]) if eliminate else E
            if eliminate:
                B = J0[:, :6]
                S = np.vstack([-np.linalg.solve(B, J0[:, 6:]), np.eye(nj)])
                s0 = np.r_[np.linalg.solve(B, e0), np.zeros(nj)]
            else:
                S, s0 = np.eye(nv), np.zeros(nv)
            Mx, rx = M @ S, r - M @ s0
            Ex, ex = E @ S, e - E @ s0
            # the ε → 0 limit, well conditioned: the least-norm least-squares point of Mx on Ex x = ex
            # (a KKT LU of the 1e-12-regularized system is itself off by ~1e-4 in the null directions)
            x_p = np.linalg.pinv(Ex) @ ex
            Z = np.linalg.svd(Ex)[2][m:].T
            x = x_p + Z @ np.linalg.lstsq(Mx @ Z, rx - Mx @ x_p, rcond=1e-10)[0]
            np.testing.assert_allclose(v, S @ x + s0, atol=1e-8, rtol=0)
            assert np.abs(A @ v - np.r_[e0, e] if eliminate else E @ v - e).max() < 1e-9


def test_compiled_levels_in_one_call_equal_the_python_hierarchy(robot):
    """`fastqp.solve_levels` (every strict level in one compiled call) gives the Python path's optimum on a
    stack whose first level is an upper-body CoG task (joint columns) that the next level's upper-body
    posture fixes entirely (so its held rows are dropped as implied), with the joints' position and rate
    bounds on, at random configurations in double and single support (< 1e-8, as the level-by-level path)."""
    from tasks.kinematic import CoGTask, FootContactTask, PostureTask
    from tasks.limits import JointPositionLimits, JointVelocityLimits
    from wbc.qp import QPSolver, TaskStack

    upper = robot.indices(robot.config.upper_body)
    state = KinematicState(robot)
    compiled_ticks, worst = 0, 0.0
    for support in ("double", "left"):
        feet = [FootContactTask(robot, s) for s in (("left", "right") if support == "double" else ("left",))]
        upper_cog = CoGTask(gain=50.0, joints=upper, axes=(0, 1))
        upper_posture = PostureTask(robot, robot.config.upper_body, gain=20.0)
        cog = CoGTask(gain=50.0)
        lower_posture = PostureTask(robot, robot.config.lower_body, gain=20.0)
        solvers = []
        for compiled in (True, False):
            stack = TaskStack(bounds=[JointPositionLimits(robot, 0.002), JointVelocityLimits(robot)])
            stack.hard_contacts = list(feet)
            stack.add(upper_cog, level=1, weight=1.0)
            stack.add(upper_posture, level=2, weight=1.0)
            stack.add(cog, level=3, weight=10.0)
            stack.add(lower_posture, level=4, weight=1.0)
            solvers.append(QPSolver(stack, mode="strict", compiled=compiled))
        rng = np.random.default_rng(5)
        for q, th, thd in _cases(robot, n=15, seed=8):
            state.update(q)
            for task in feet:
                task.hold(state)
            upper_cog.set_target(state.p_world_com + rng.normal(scale=0.02, size=3))
            cog.set_target(state.p_world_com + rng.normal(scale=0.02, size=3))
            upper_posture.set_target(th, thd)
            lower_posture.set_target(th, thd)
            v_fast, v_slow = (s.solve(state) for s in solvers)
            assert not solvers[1].info.compiled
            compiled_ticks += solvers[0].info.compiled
            worst = max(worst, float(np.abs(v_fast - v_slow).max()))
            for task in feet:
                A, b = task.residual(state)
                assert np.abs(A @ v_fast - b).max() < 1e-9
            # the upper body follows its posture level exactly (its CoG level's rows were implied)
            np.testing.assert_allclose(v_fast[6 + upper], v_slow[6 + upper], atol=1e-8, rtol=0)
    # random configurations: some QPs need the backend (measured: G1 30 of 30 compiled, TALOS 16)
    assert compiled_ticks >= 15, compiled_ticks
    assert worst < 1e-8, worst


def test_strict_keeps_the_levels_above_when_a_lower_level_fails(g1, caplog):
    """Far-off targets in single support with the limits on: a strict level below the first may be
    unsolvable by the backend; the tick then keeps the optimum of the levels above (contacts held, every
    bound met), logs it once per episode and counts it, instead of falling back to a zero command."""
    ctrl = QPController(g1, QPConfig(mode="strict"))
    state = KinematicState(g1)
    dt = ctrl.config.dt
    with caplog.at_level(logging.WARNING, logger="wbc.controller"):
        for support in ("left", "right"):
            for q, th, thd in _cases(g1, n=10, seed=4):
                state.update(q)
                v = ctrl.step(state, _ref(state, th + 0.3 * np.sign(th), 20 * thd, support))
                assert not ctrl.info["fallback"], ctrl.info
                info = ctrl.solver.info
                # the backend's answers are accepted within 1e-6 (QPSolver._verify); DAQP's here: ~2e-7
                assert info.max_eq_residual <= 1e-9 and info.max_bound_violation <= 1e-6, info
                theta_dot = v[6:]
                assert np.all(np.abs(theta_dot) <= g1.v_max + 1e-6)
                theta = q[7:] + theta_dot * dt
                assert np.all(theta >= np.minimum(g1.q_lower, q[7:]) - 1e-9)
                assert np.all(theta <= np.maximum(g1.q_upper, q[7:]) + 1e-9)
    assert ctrl.truncated_count >= 1 and ctrl.fallback_count == 0
    assert sum("truncated" in r.message for r in caplog.records) == 1  # logged once per episode


def test_compiled_rate_bounds_equal_the_bounds_intersected(robot):
    """The position and velocity limits' compiled pass (`tasks.limits.combined_rate_bounds`) gives the same
    numbers as each bound's `joint_rate_bounds` intersected with np.maximum/np.minimum: inside the range, at
    and beyond the limits (a joint outside may return, not go further), and NaN kept."""
    from tasks.limits import JointPositionLimits, JointVelocityLimits, combined_rate_bounds

    pos, vel = JointPositionLimits(robot, 0.002), JointVelocityLimits(robot, 0.5)
    state = KinematicState(robot)
    rng = np.random.default_rng(4)
    for k in range(200):
        q = robot.random_configuration(rng)
        span = robot.q_upper - robot.q_lower
        q[7:] = robot.q_lower + span * rng.uniform(-0.1, 1.1, robot.nj)  # some outside the range
        q[7:][rng.random(robot.nj) < 0.1] = robot.q_upper[0] if k % 2 else robot.q_lower[0]
        if k == 7:
            q[7 + 3] = np.nan
        state.q = q
        lb0, ub0 = pos.joint_rate_bounds(state)
        lo, hi = vel.joint_rate_bounds(state)
        expect = np.maximum(lb0, lo), np.minimum(ub0, hi)
        got = combined_rate_bounds([pos, vel], state)
        assert got is not None
        np.testing.assert_array_equal(got[0], expect[0])
        np.testing.assert_array_equal(got[1], expect[1])
    assert combined_rate_bounds([vel, pos], state) is None and combined_rate_bounds([pos], state) is None


def test_gravity_torque_rows_are_the_joints_derivative_and_carry_no_foot(robot):
    """tasks.limits.GravityTorqueLimits: the watched joints carry no sole; G v = ±∂τ_g/∂q v dt against central
    finite differences of pinocchio's τ_g on the manifold (the base's orientation counts: it tilts the load)."""
    lim = GravityTorqueLimits(robot, 0.002, ratio=1.0, watch=0.0)
    model = robot.model
    for fid in robot.sole_frame_id.values():
        j = model.frames[fid].parentJoint
        while j > 0:
            assert model.joints[j].idx_v not in lim.cols
            j = model.parents[j]
    assert len(lim.cols) >= 10
    rng = np.random.default_rng(3)
    state = KinematicState(robot)
    for _ in range(5):
        q = robot.random_configuration(rng, margin=0.1)
        state.update(q)
        G, h = lim.rows(state)
        m = len(lim.cols)
        assert G.shape == (2 * m, robot.nv)
        v = rng.normal(size=robot.nv)
        eps = 1e-6
        fd = (lim.torques(robot.integrate(q, v, eps)) - lim.torques(robot.integrate(q, v, -eps))) / (2 * eps)
        assert np.abs(G[:m] @ v / 0.002 - fd).max() < 1e-5 * max(1.0, np.abs(fd).max())
        assert np.allclose(G[m:], -G[:m])
        assert np.allclose(h[:m], lim.bound - lim.torques(q)) or np.any(np.abs(lim.torques(q)) > lim.bound)


def test_qp_keeps_the_upper_body_torques_within_the_bound(robot):
    """With torque_limits the commanded upper body's static torques stay within torque_ratio of the effort
    limits (to the one-tick linearization, 0.2 %; 1.0000 and 1.0003 measured) while the same reference without
    them goes beyond."""
    ratio = 0.3
    rng = np.random.default_rng(5)
    lim = GravityTorqueLimits(robot, 0.002, ratio=ratio)
    upper = robot.indices(robot.config.upper_body)
    targets = []  # random upper-body postures on the standing legs: the one that loads a joint most
    for _ in range(30):
        q = robot.q_nominal.copy()
        q[7 + upper] = robot.random_configuration(rng, margin=0.2)[7 + upper]
        targets.append((float(np.max(np.abs(lim.torques(q)) / lim.bound)), q[7:]))
    target = max(targets, key=lambda x: x[0])[1]
    worst = {}
    for on in (True, False):
        ctrl = QPController(robot, QPConfig(torque_limits=on, torque_ratio=ratio))
        state = KinematicState(robot)
        q = robot.q_nominal.copy()
        theta = robot.q_nominal[7:].copy()
        worst[on] = 0.0
        for k in range(1000):
            state.update(q)
            worst[on] = max(worst[on], float(np.max(np.abs(lim.torques(q)) / lim.bound)))
            th = theta.copy()
            th[upper] += min(1.0, k / 500) * (target[upper] - theta[upper])
            v = ctrl.step(state, Reference(theta_K=th, support="double"))
            assert not ctrl.info["fallback"], ctrl.info
            q = robot.integrate(q, v, 0.002)
    assert worst[False] > 1.2, worst
    assert worst[True] <= 1.002, worst


def test_torque_ratio_out_of_range_is_a_clear_error():
    with pytest.raises(ConfigError, match=r"^torque_ratio must be in \(0, 1\], got 1.5$"):
        QPConfig(torque_ratio=1.5)
