"""The balance reference: desired CoG motion from the measured ZMP (Eqs. 3-7)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tasks.base import ParamView
from wbc.balance.polygon import SupportPolygon, clamp_xy
from wbc.balance.preview import ZMPPreview
from wbc.jit import AVAILABLE, njit, py_hypot

_WARM: list[bool] = [False]  # `_balance_step` loaded in this process


def zmp_from_model(
    p_com: np.ndarray, a_com: np.ndarray, z_ground: float = 0.0, g: float = 9.81
) -> np.ndarray:
    """x_ZMP from the inverted pendulum, Eqs. 3-5 solved for the ZMP: x_ZMP = x_CoG − ẍ_CoG / ω² (2,) [m]."""
    omega2 = (a_com[2] + g) / (p_com[2] - z_ground)
    return p_com[:2] - a_com[:2] / omega2


@dataclass(frozen=True)
class BalanceConfig:
    """Gains of the balance reference. Units: 1/s (γ, k_dcm), 1/s² and 1/s (height PD), m. Frozen: a
    `BalanceReference` reads them once (`dataclasses.replace` makes another)."""

    gamma: float = 0.3  # ZMP P-controller γ_x = γ_y (Eqs. 6-7); faster loops overshoot on fast arm motions
    k_dcm: float = 3.0  # divergent-component feedback that keeps the integrated pendulum bounded
    k_height: float = 25.0  # height regulator stiffness
    d_height: float = 10.0  # height regulator damping
    zmp_margin: float = 0.01  # the commanded ZMP is kept this far inside the polygon
    max_target_speed: float = 0.15  # [m/s] bound on how fast the CoG target moves (ZMP loop)
    # [m/s] the CoG target's speed in a weight shift onto one foot. A lift needs the CoG and its capture point
    # ξ = c + ċ/ω both inside the stance sole, so ċ ≤ ω (w − 2 m): 0.11 m/s for the G1 (ω ≈ 3.6 /s, sole
    # width w = 5 cm, margins m = 1 cm); at 0.15 m/s the CoG overshot the sole's outer edge (walk1_subject1).
    # With the stepping stabilizer (wbc.balance.CoGStabilizer) the real CoG follows the target (0.06 m/s before it: a shift across the
    # G1's 22-cm stance took longer than the lift timeout on 131_01 x2, measured)
    shift_speed: float = 0.1
    # the preview's correction from the measured ZMP (Eqs. 6-7 around the planned ZMP) is bounded by this [m]
    max_preview_correction: float = 0.03
    # [s] the ZMP preview's look-ahead over the support plan (Kajita et al. 2003: 1.6 s; its gains have decayed
    # to ~0 after ~2/ω, 0.55 s for the G1's CoG height)
    preview_seconds: float = 1.6
    g: float = 9.81


class BalanceReference:
    """Desired CoG motion from the measured ZMP (Eqs. 3-7).

    ZMP P-controller (Eqs. 6-7): the desired ZMP moves towards the polygon centre x_P at the rate
    γ (x_P − x_ZMP) of the *measured* ZMP. In quasi-static balance the ZMP is the CoG's ground projection,
    so this rate moves the CoG target c* (integrated): a robot whose real CoG lies behind the model's (servo
    sag, model error) sees its ZMP near the heel, and the target moves forwards until the measured ZMP is
    back at x_P. The CoG reference reaches c* along the inverted pendulum of Eqs. 3-4, c̈ = ω² (c − z_cmd),
    integrated, with ω from Eq. 5 using the height regulator's z̈ (the paper resolves ω this way). The
    pendulum is unstable; as in Sugihara's ZMP manipulation (the paper's [20]) the commanded ZMP adds
    feedback on the divergent component ξ = c + ċ/ω, z_cmd = c* + (1 + k_dcm/ω)(ξ − c*), clamped inside the
    polygon, so ξ → c* and the commanded ZMP stays feasible. z_CoG follows `height_target` through a
    separate PD height regulator.
    """

    def __init__(self, config: BalanceConfig | None = None, compiled: bool = True):
        self.config = config or BalanceConfig()
        # the state, one array (the compiled step's): c* (2), p (3), v (3), z_cmd (2); `target`, `p`, `v` and
        # `z_cmd` are views of it, written in place by every step (copy one to keep it)
        self._state = np.zeros(10)
        self._target, self._p, self._v, self._z_cmd = (
            self._state[0:2],
            self._state[2:5],
            self._state[5:8],
            self._state[8:10],
        )
        self.height_target = 0.0
        self.initialized = False
        self.preview: ZMPPreview | None = None  # set by `step_preview`, restarted after a plain `step`
        self._previewing = False
        self.correction = np.zeros(2)  # [m] the feedback of the measured ZMP on the preview's CoG
        self.zmp_planned = np.zeros(2)  # [m] the preview model's ZMP of this tick
        # `advance` in one compiled call (`_balance_step`); the Python path is the reference it is tested
        # against (tests/test_balance.py)
        self.compiled = compiled and AVAILABLE
        if self.compiled:
            cfg = self.config
            self._gains = np.array(
                (cfg.gamma, cfg.k_dcm, cfg.k_height, cfg.d_height, cfg.zmp_margin, cfg.max_target_speed,
                 cfg.shift_speed, cfg.g), dtype=float,
            )  # fmt: skip
            if not _WARM[0]:  # (loaded from numba's cache now, not in a control tick)
                rows, z2 = np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0]]), np.zeros(2)
                _balance_step(np.zeros(10), self._gains, 0.002, rows, z2, False, z2, z2, 0.7)
                _WARM[0] = True

    # views of `_state` (`tasks.base.ParamView`: reading gives the view, setting copies into it)
    target = ParamView()  # c*: the CoG ground target (2,) [m]
    p = ParamView()  # the desired CoG (3,) [m]
    v = ParamView()  # the desired CoG velocity (3,) [m/s]
    z_cmd = ParamView()  # the commanded ZMP (2,) [m]

    def reset(
        self, p_com: np.ndarray, zmp: np.ndarray | None = None, v_com: np.ndarray | None = None
    ) -> None:
        self.p = np.asarray(p_com, dtype=float)
        self.v = 0.0 if v_com is None else np.asarray(v_com, dtype=float)
        self.target = self.p[:2]
        self.z_cmd = self.target
        self.height_target = float(self.p[2])
        self.initialized = True

    def step(
        self,
        dt: float,
        polygon: SupportPolygon,
        zmp_measured: np.ndarray,
        target_polygon: SupportPolygon | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt [s]; returns the desired CoG position and velocity, each (3,) [m, m/s] (copies).

        `polygon` is the support polygon (where the ZMP can be); `target_polygon`, if given, where the CoG
        should go (a weight shift onto one foot: x_P is that foot's centre), else `polygon`.
        """
        self.advance(dt, polygon, zmp_measured, target_polygon)
        return self.p.copy(), self.v.copy()

    def advance(
        self,
        dt: float,
        polygon: SupportPolygon,
        zmp_measured: np.ndarray,
        target_polygon: SupportPolygon | None = None,
    ) -> None:
        """`step` without the copies: the desired CoG is then `p` and `v` (views, until the next step)."""
        self._previewing = False
        if self.compiled:
            rows, _ = polygon.kernel_arrays()
            shifting = target_polygon is not None
            goal = target_polygon.centre if shifting else polygon.centre  # type: ignore[union-attr]
            _balance_step(
                self._state,
                self._gains,
                dt,
                rows,
                polygon.centre,
                shifting,
                goal,
                zmp_measured,
                self.height_target,
            )
            return
        cfg = self.config
        # on Python floats: 2- and 3-vectors, where numpy's per-call cost dominates
        tx, ty = self.target.tolist()
        if target_polygon is None:
            # Eqs. 6-7: the target moves at γ (x_P − x_ZMP), clamped into the polygon
            gx, gy = polygon.centre.tolist()
            zx, zy = float(zmp_measured[0]), float(zmp_measured[1])
            mx, my = polygon.clamp_xy(
                tx + cfg.gamma * (gx - zx) * dt, ty + cfg.gamma * (gy - zy) * dt, cfg.zmp_margin
            )
            sx, sy = mx - tx, my - ty
            speed = cfg.max_target_speed
        else:
            # a weight shift: the target goes to the stance foot's centre x_P (a 5 cm wide G1 sole leaves no
            # room for the P-controller's slow approach, Eqs. 6-7: it stopped 1.5 cm inside the inner edge,
            # and the pendulum lifted the other foot with its DCM at the edge, measured on walk1_subject1)
            gx, gy = target_polygon.centre.tolist()
            sx, sy = gx - tx, gy - ty
            speed = cfg.shift_speed
        # every move of the target, the clamp into a new (e.g. one-foot) polygon included, at most
        # max_target_speed (shift_speed in a weight shift): a weight shift onto one foot is a ramp, not a step
        norm = math.hypot(sx, sy)
        limit = speed * dt
        if norm > limit:
            sx, sy = sx * limit / norm, sy * limit / norm
        tx, ty = tx + sx, ty + sy
        self.target = (tx, ty)
        px, py, pz = self.p.tolist()
        vx, vy, vz = self.v.tolist()
        a_z = cfg.k_height * (self.height_target - pz) - cfg.d_height * vz
        omega = math.sqrt(max(a_z + cfg.g, 1e-9) / max(pz, 1e-3))  # Eq. 5 (ground at z = 0)
        k = 1.0 + cfg.k_dcm / omega
        zcx, zcy = polygon.clamp_xy(
            tx + k * (px + vx / omega - tx), ty + k * (py + vy / omega - ty), cfg.zmp_margin
        )
        self.z_cmd = (zcx, zcy)
        w2 = omega * omega
        vx, vy, vz = vx + w2 * (px - zcx) * dt, vy + w2 * (py - zcy) * dt, vz + a_z * dt  # Eqs. 3-4
        self.v = (vx, vy, vz)
        self.p = (px + vx * dt, py + vy * dt, pz + vz * dt)

    def step_preview(
        self, dt: float, zmp_window: np.ndarray, zmp_measured: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance by dt [s] along the planned reference ZMP `zmp_window` (·, 2) [m] (this sample and the
        next ones, `SupportPreview.window`): the horizontal CoG from ZMP preview control (`ZMPPreview`,
        Kajita et al. 2003, the paper's ref. [4], on Eqs. 3-5), plus the ZMP P-controller of Eqs. 6-7 as
        feedback on the measured ZMP, around the planned one: the correction moves at γ (p_plan − x_ZMP),
        bounded by `max_preview_correction`. The height follows the height regulator. Returns the desired
        CoG position and velocity, each (3,) [m, m/s]."""
        cfg = self.config
        if self.preview is None or self.preview.dt != dt:
            self.preview = ZMPPreview(dt, max(float(self.p[2]), 0.1), cfg.preview_seconds, g=cfg.g)
            self._previewing = False
        pv = self.preview
        if not self._previewing:  # (re)start from the reference's own CoG: no jump of the target
            pv.reset(self.p[:2] - self.correction, self.v[:2])
            self._previewing = True
        c, cd, _, p_plan = pv.step(zmp_window)
        self.zmp_planned = p_plan
        zx, zy = float(zmp_measured[0]), float(zmp_measured[1])
        k = cfg.gamma * dt
        cx = self.correction[0] + k * (float(p_plan[0]) - zx)
        cy = self.correction[1] + k * (float(p_plan[1]) - zy)
        norm, lim = math.hypot(cx, cy), cfg.max_preview_correction
        if norm > lim:
            cx, cy = cx * lim / norm, cy * lim / norm
        self.correction = np.array((cx, cy))
        pz, vz = float(self.p[2]), float(self.v[2])
        a_z = cfg.k_height * (self.height_target - pz) - cfg.d_height * vz
        vz += a_z * dt
        self.v = (float(cd[0]), float(cd[1]), vz)
        self.p = (float(c[0]) + cx, float(c[1]) + cy, pz + vz * dt)
        self.target = self.p[:2]
        self.z_cmd = p_plan
        return self.p.copy(), self.v.copy()


@njit
def _balance_step(state, gains, dt, rows, centre, shifting, goal, zmp, height_target):  # noqa: PLR0913
    """`BalanceReference.advance` on its state array (c*, p, v, z_cmd), compiled: the same operations in the same
    order (Python's `math.hypot` as `py_hypot`). `gains`: γ, k_dcm, k_height, d_height, zmp_margin,
    max_target_speed, shift_speed, g; `rows`, `centre`: the support polygon's (`SupportPolygon.kernel_arrays`);
    `goal`: the weight shift's x_P when `shifting`."""
    gamma, k_dcm, k_height, d_height, margin = gains[0], gains[1], gains[2], gains[3], gains[4]
    tx, ty = state[0], state[1]
    if not shifting:  # Eqs. 6-7
        mx, my = clamp_xy(
            tx + gamma * (centre[0] - zmp[0]) * dt,
            ty + gamma * (centre[1] - zmp[1]) * dt,
            rows,
            centre,
            margin,
        )
        sx, sy = mx - tx, my - ty
        speed = gains[5]
    else:
        sx, sy = goal[0] - tx, goal[1] - ty
        speed = gains[6]
    norm = py_hypot(sx, sy)
    limit = speed * dt
    if norm > limit:
        sx, sy = sx * limit / norm, sy * limit / norm
    tx, ty = tx + sx, ty + sy
    px, py, pz, vx, vy, vz = state[2], state[3], state[4], state[5], state[6], state[7]
    a_z = k_height * (height_target - pz) - d_height * vz
    num = a_z + gains[7]
    if 1e-9 > num:  # (max(num, 1e-9) as Python's max takes its arguments)
        num = 1e-9
    den = pz
    if 1e-3 > den:
        den = 1e-3
    omega = math.sqrt(num / den)  # Eq. 5
    k = 1.0 + k_dcm / omega
    zcx, zcy = clamp_xy(
        tx + k * (px + vx / omega - tx), ty + k * (py + vy / omega - ty), rows, centre, margin
    )
    w2 = omega * omega
    vx, vy, vz = vx + w2 * (px - zcx) * dt, vy + w2 * (py - zcy) * dt, vz + a_z * dt  # Eqs. 3-4
    state[0], state[1] = tx, ty
    state[2], state[3], state[4] = px + vx * dt, py + vy * dt, pz + vz * dt
    state[5], state[6], state[7] = vx, vy, vz
    state[8], state[9] = zcx, zcy
