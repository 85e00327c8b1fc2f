"""Robot configs: the loader of the TOML files in `robots/` (one per robot).

A config names the URDF (inside an installed wheel, or a path), the actuated joints in URDF order, the two
sole frames with their support rectangles and pressure-sensor points, the nominal standing pose, servo
gains and joint groups. Adding a humanoid means writing one TOML file there (or anywhere, passed by path);
see the README.
"""

from __future__ import annotations

import fnmatch
import importlib.metadata
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robots import CONFIG_DIR
from wbc.errors import ConfigError, ModelError, UnknownRobotError

SIDES = ("left", "right")
#: Joint roles a config names per side in [roles.left] / [roles.right]: the joints the stabilizers (servo
#: deflection, foot damping) and the stepper act on.
ROLES = ("hip_flexion", "hip_abduction", "knee", "ankle_flexion", "ankle_inversion")


@dataclass(frozen=True)
class SoleConfig:
    """One sole: its frame, support rectangle and pressure sensors, all in the sole frame [m]."""

    side: str
    frame: str
    parent: str | None  # set when the frame is added to the model (the URDF lacks it)
    offset: np.ndarray  # (3,) sole origin in the parent link frame, used only with `parent`
    rectangle: tuple[float, float, float, float]  # x_min, x_max, y_min, y_max
    sensors: np.ndarray  # (4, 3) sensor points on the sole plane
    sensor_radius: float  # radius of the contact sphere at each sensor


@dataclass(frozen=True)
class ServoConfig:
    kp: float  # [N·m/rad]
    kd: float  # [N·m·s/rad]
    armature: float  # [kg·m²]
    damping: float  # [N·m·s/rad]


@dataclass(frozen=True)
class UnitreeConfig:
    """The ``[unitree]`` table: the robot behind the unitree_hg low-level messages (`wbc.live.unitree`).

    `motors`: the joint of each motor slot (slot i drives motors[i]; slots past them are unused).
    `kp` [N·m/rad], `kd` [N·m·s/rad], `effort` [N·m]: per motor slot, the gains sent in every command and
    the torque limit of the feed-forward (default: the URDF's, which the simulator clamps every torque to). `damping_kd`: the kd of the damping stop (kp 0).
    `mode_pr`: the ankle/waist mode sent (0: pitch/roll). `feedforward`: "static" (the joint torques that hold
    the commanded posture on both feet, `wbc.balance.contact_wrench.StaticTorques`) or "none".
    `sim_mode_machine`: the `mode_machine` the simulator reports.
    """

    motors: tuple[str, ...]
    kp: np.ndarray
    kd: np.ndarray
    effort: np.ndarray
    damping_kd: float = 2.0
    mode_pr: int = 0
    feedforward: str = "static"
    sim_mode_machine: int = 5


@dataclass(frozen=True)
class RobotConfig:
    name: str
    description: str
    source: Path  # the TOML file
    urdf_path: Path
    package_dirs: tuple[Path, ...]  # where `package://NAME/...` resolves: NAME is a folder in one of them
    root_link: str
    joints: tuple[str, ...]
    groups: dict[str, tuple[str, ...]]
    soles: dict[str, SoleConfig]
    nominal: dict[str, float]
    servos: dict[str, ServoConfig]
    raw: dict[str, Any] = field(repr=False)
    # [roles]: per side, the joint that plays each role the stabilizers and the stepper use
    roles: dict[str, dict[str, str]] = field(default_factory=dict)
    unitree: UnitreeConfig | None = None  # [unitree]: the unitree_hg low-level link, if the robot has one
    # [stepping] swing_follow_human: the default of `SteppingConfig.swing_follow_human` for this robot
    swing_follow_human: bool = True
    # [stepping] swing_yield_d_min [m]: the default of `QPConfig.swing_yield_d_min` for this robot (None: d_min)
    swing_yield_d_min: float | None = None
    # [stepping] kick_follow_human, kick_pace: the defaults of `SteppingConfig`'s for this robot (a kick: a
    # planned single support whose human sole rises above the step and lands back in place)
    kick_follow_human: bool = False
    kick_pace: float = 1.0
    kick_balance_weight: float = 1.0
    # [analytic] w_angular_momentum: the default of `AnalyticConfig.w_angular_momentum` for this robot (0: Eq. 14)
    analytic_w_angular_momentum: float = 0.0

    def role(self, side: str, name: str) -> str:
        """The joint of `side` ("left"/"right") with role `name` (one of `ROLES`)."""
        try:
            return self.roles[side][name]
        except KeyError:
            raise ConfigError(
                f"{self.source}: no joint for role {name!r} of side {side!r} in [roles.{side}]; "
                f"roles: {', '.join(ROLES)}"
            ) from None

    @property
    def upper_body(self) -> tuple[str, ...]:
        return self.groups["upper_body"]

    @property
    def lower_body(self) -> tuple[str, ...]:
        return self.groups["left_leg"] + self.groups["right_leg"]


def available_robots() -> list[str]:
    """Names of the robots with a config in `robots/`, sorted."""
    return sorted(p.stem for p in CONFIG_DIR.glob("*.toml"))


def _share_dir(package: str, source: Path) -> Path:
    """The cmeel `share/` folder of an installed wheel (e.g. example-robot-data)."""
    try:
        dist = importlib.metadata.distribution(package)
    except importlib.metadata.PackageNotFoundError as exc:
        raise ModelError(
            f"{source}: [urdf] package = {package!r} is not installed; install it with pip "
            f"(`pip install {package}`) or give [urdf] path as a file path without `package`"
        ) from exc
    share = Path(str(dist.locate_file("cmeel.prefix/share")))
    if not (share / package).is_dir():
        raise ModelError(f"{source}: package {package!r} has no folder {share / package}")
    return share


def _stepping(table: Any, source: Path) -> dict[str, Any]:
    """[stepping]: the robot's stepping defaults: `swing_follow_human` (a bool, default true),
    `swing_yield_d_min` (a number >= 0 [m], default: none, the controller's d_min), and for kicks
    `kick_follow_human` (a bool, default false), `kick_pace` (a number in (0, 1], default 1) and
    `kick_balance_weight` (a number >= 1, default 1)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [stepping] must be a table, got {type(table).__name__}")
    keys = (
        "swing_follow_human",
        "swing_yield_d_min",
        "kick_follow_human",
        "kick_pace",
        "kick_balance_weight",
    )
    unknown = sorted(set(table) - set(keys))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) in [stepping]: {', '.join(unknown)}; valid: {', '.join(keys)}"
        )
    out: dict[str, Any] = {}
    for key, default in (("swing_follow_human", True), ("kick_follow_human", False)):
        value = table.get(key, default)
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: [stepping] {key} must be true or false, got {value!r}")
        out[key] = value

    def number(key: str, default: float | None, ok, expected: str) -> float | None:
        value = table.get(key, default)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float) or not ok(value):
            raise ConfigError(f"{source}: [stepping] {key} must be {expected}, got {value!r}")
        return float(value)

    out["swing_yield_d_min"] = number(
        "swing_yield_d_min", None, lambda d: math.isfinite(d) and d >= 0, "a number >= 0 [m]"
    )
    out["kick_pace"] = number(
        "kick_pace", 1.0, lambda p: 0 < p <= 1, "a number in (0, 1] (1: the human's pace)"
    )
    out["kick_balance_weight"] = number(
        "kick_balance_weight",
        1.0,
        lambda w: math.isfinite(w) and w >= 1,
        "a number >= 1 (a factor on w_balance)",
    )
    return out


def _analytic(table: Any, source: Path) -> dict[str, Any]:
    """[analytic]: the robot's analytic-controller defaults, `w_angular_momentum` (a number >= 0, default 0)."""
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: [analytic] must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - {"w_angular_momentum"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown key(s) in [analytic]: {', '.join(unknown)}; valid: w_angular_momentum"
        )
    w = table.get("w_angular_momentum", 0.0)
    if isinstance(w, bool) or not isinstance(w, int | float) or not (math.isfinite(w) and w >= 0):
        raise ConfigError(f"{source}: [analytic] w_angular_momentum must be a number >= 0, got {w!r}")
    return {"analytic_w_angular_momentum": float(w)}


def _require(table: dict[str, Any], key: str, source: Path, where: str) -> Any:
    if key not in table:
        raise ConfigError(f"{source}: missing key {key!r} in [{where}]")
    return table[key]


def _vec(value: Any, shape: tuple[int, ...], source: Path, where: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ConfigError(f"{source}: {where} must be finite numbers of shape {shape}, got {value!r}")
    return arr


#: Motor slots of the unitree_hg messages.
UNITREE_SLOTS = 35


def _unitree(t: dict[str, Any], joints: tuple[str, ...], path: Path) -> UnitreeConfig:
    """The [unitree] table (see `UnitreeConfig`); gains by [[unitree.gain]] rules (first `match` glob wins)."""
    motors = tuple(str(m) for m in _require(t, "motors", path, "unitree"))
    unknown = [m for m in motors if m not in joints]
    if unknown:
        raise ConfigError(f"{path}: [unitree] motors {unknown} are not in `joints`")
    if len(set(motors)) != len(motors) or len(motors) > UNITREE_SLOTS:
        raise ConfigError(f"{path}: [unitree] motors must be distinct joints, at most {UNITREE_SLOTS}")
    missing = [j for j in joints if j not in motors]
    if missing:
        raise ConfigError(f"{path}: [unitree] motors lacks joints {missing} (every joint needs a motor slot)")
    rules = _require(t, "gain", path, "unitree")
    kp, kd, effort = (np.zeros(len(motors)) for _ in range(3))
    for i, m in enumerate(motors):
        for rule in rules:
            if fnmatch.fnmatchcase(m, rule["match"]):
                kp[i], kd[i] = float(rule["kp"]), float(rule["kd"])
                effort[i] = float(rule.get("effort", np.inf))
                break
        else:
            raise ConfigError(
                f'{path}: no [[unitree.gain]] rule matches motor {m!r}; add one with match = "*"'
            )
    if not (np.all(kp >= 0) and np.all(kd >= 0) and np.all(effort > 0)):
        raise ConfigError(f"{path}: [[unitree.gain]] kp, kd must be >= 0 and effort > 0")
    feedforward = str(t.get("feedforward", "static"))
    if feedforward not in ("static", "none"):
        raise ConfigError(f"{path}: [unitree] feedforward = {feedforward!r}; valid: static, none")
    return UnitreeConfig(
        motors=motors,
        kp=kp,
        kd=kd,
        effort=effort,
        damping_kd=float(t.get("damping_kd", 2.0)),
        mode_pr=int(t.get("mode_pr", 0)),
        feedforward=feedforward,
        sim_mode_machine=int(t.get("sim_mode_machine", 5)),
    )


def load_config(robot: str | Path) -> RobotConfig:
    """Load a robot config by name (see `available_robots()`) or by path to a TOML file.

    Only the file is checked here; names of frames and joints are checked against the URDF when the
    model is built (`wbc.model.RobotModel`).
    """
    path = Path(robot)
    if path.suffix == ".toml":
        if not path.is_file():
            raise UnknownRobotError(f"robot config file {path} does not exist")
    else:
        path = CONFIG_DIR / f"{robot}.toml"
        if not path.is_file():
            raise UnknownRobotError(
                f"unknown robot {str(robot)!r}; known robots: {', '.join(available_robots())} "
                "(or pass the path of a .toml config)"
            )
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc

    urdf = _require(raw, "urdf", path, "top level")
    urdf_rel = _require(urdf, "path", path, "urdf")
    if "package" in urdf:
        share = _share_dir(urdf["package"], path)
        urdf_path = share / urdf["package"] / urdf_rel
        package_dirs: tuple[Path, ...] = (share,)
    else:
        urdf_path = (path.parent / urdf_rel).resolve()
        package_dirs = tuple((path.parent / d).resolve() for d in urdf.get("package_dirs", []))
    if not urdf_path.is_file():
        raise ModelError(f"{path}: URDF file {urdf_path} does not exist ([urdf] path = {urdf_rel!r})")

    joints = tuple(_require(raw, "joints", path, "top level"))
    if len(set(joints)) != len(joints):
        raise ConfigError(f"{path}: `joints` lists a joint twice")
    groups = {k: tuple(v) for k, v in _require(raw, "groups", path, "top level").items()}
    for key in ("left_leg", "right_leg", "upper_body"):
        _require(groups, key, path, "groups")
    for gname, members in groups.items():
        unknown = [j for j in members if j not in joints]
        if unknown:
            raise ConfigError(f"{path}: [groups] {gname} names joints not in `joints`: {unknown}")

    soles = {}
    sole_tables = _require(raw, "soles", path, "top level")
    for side in SIDES:
        t = _require(sole_tables, side, path, "soles")
        where = f"soles.{side}"
        rect = _vec(_require(t, "rectangle", path, where), (4,), path, f"[{where}] rectangle")
        if not (rect[0] < rect[1] and rect[2] < rect[3]):
            raise ConfigError(f"{path}: [{where}] rectangle must be x_min < x_max, y_min < y_max, got {rect}")
        soles[side] = SoleConfig(
            side=side,
            frame=_require(t, "frame", path, where),
            parent=t.get("parent"),
            offset=_vec(t.get("offset", [0.0, 0.0, 0.0]), (3,), path, f"[{where}] offset"),
            rectangle=(float(rect[0]), float(rect[1]), float(rect[2]), float(rect[3])),
            sensors=_vec(_require(t, "sensors", path, where), (4, 3), path, f"[{where}] sensors"),
            sensor_radius=float(_require(t, "sensor_radius", path, where)),
        )

    nominal = {k: float(v) for k, v in raw.get("nominal", {}).items()}
    unknown = [j for j in nominal if j not in joints]
    if unknown:
        raise ConfigError(f"{path}: [nominal] names joints not in `joints`: {unknown}")

    roles: dict[str, dict[str, str]] = {}
    role_tables = _require(raw, "roles", path, "top level")
    for side in SIDES:
        t = _require(role_tables, side, path, "roles")
        unknown_roles = [r for r in t if r not in ROLES]
        if unknown_roles:
            raise ConfigError(
                f"{path}: [roles.{side}] unknown roles {unknown_roles}; valid: {', '.join(ROLES)}"
            )
        for r in ROLES:
            j = _require(t, r, path, f"roles.{side}")
            if j not in joints:
                raise ConfigError(f"{path}: [roles.{side}] {r} = {j!r} is not in `joints`")
        roles[side] = {r: str(t[r]) for r in ROLES}

    servo_rules = _require(raw, "servo", path, "top level")
    servos = {}
    for j in joints:
        for rule in servo_rules:
            if fnmatch.fnmatchcase(j, rule["match"]):
                servos[j] = ServoConfig(
                    kp=float(rule["kp"]),
                    kd=float(rule["kd"]),
                    armature=float(rule.get("armature", 0.0)),
                    damping=float(rule.get("damping", 0.0)),
                )
                break
        else:
            raise ConfigError(f'{path}: no [[servo]] rule matches joint {j!r}; add one with match = "*"')

    return RobotConfig(
        unitree=_unitree(raw["unitree"], joints, path) if "unitree" in raw else None,
        **_stepping(raw.get("stepping", {}), path),
        **_analytic(raw.get("analytic", {}), path),
        name=str(raw.get("name", path.stem)),
        description=str(raw.get("description", "")),
        source=path,
        urdf_path=urdf_path,
        package_dirs=package_dirs,
        root_link=_require(urdf, "root_link", path, "urdf"),
        joints=joints,
        groups=groups,
        soles=soles,
        nominal=nominal,
        servos=servos,
        raw=raw,
        roles=roles,
    )
