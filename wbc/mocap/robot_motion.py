"""Robot motions (root pose + joint angles per frame) from retargeters, read and written safely.

Files (chosen by suffix, in `load_robot_motion` and `save_robot_motion`):

* ``.pkl`` / ``.pickle``: the dict GMR (General Motion Retargeting) writes: ``fps`` (number > 0),
  ``root_pos`` (T, 3) m, ``root_rot`` (T, 4) quaternion xyzw (scalar last), ``dof_pos`` (T, nj) rad
  in the robot model's joint order, optional ``local_body_pos`` (T, nb, 3) and ``link_body_list``
  (nb names), either may be None.  Read through a restricted unpickler: only numpy's array and
  scalar reconstruction may be named, any other global is refused before it is called (pickle
  protocols 3-5; GMR writes 4).  The pickle has no joint names: they come from ``joint_names=``,
  else from ``dof_names`` of the sidecar ``<stem>.json`` next to the file (which our writer writes).
* ``.npz``: the same keys without pickle (``allow_pickle=False``), ``fps`` 0-d, plus optional
  ``joint_names`` (nj,) str and ``times`` (T,) s, which our writer adds.
* ``.csv`` (BeyondMimic / LAFAN1-retargeted style): one frame per line, comma separated,
  ``x, y, z, qx, qy, qz, qw, q_1 ... q_nj`` (root position m, root quaternion xyzw, joint angles
  rad).  Optional first line ``# fps=30; joints=name_1,name_2,...``; without it pass
  ``joint_names=`` and ``fps=``.  Other lines starting with ``#`` and blank lines are skipped.

Times are ``arange(T) / fps`` unless the file stores them.  Every form round-trips bit for bit.
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import ConfigError, MocapFormatError
from wbc.mocap._text import MAX_FILE_BYTES, parse_rows, read_text

SUFFIXES: tuple[str, ...] = (".pkl", ".pickle", ".npz", ".csv")
_VALID = ".pkl, .pickle (GMR pickle), .npz (pickle-free arrays), .csv (one frame per line)"
_REQUIRED = ("fps", "root_pos", "root_rot", "dof_pos")
_OPTIONAL = ("local_body_pos", "link_body_list")
_NPZ_EXTRA = ("joint_names", "times")
#: Quaternions whose norm is this close to 1 are kept bit for bit (so reading is idempotent).
_UNIT_TOL = 1e-12


@dataclass
class RobotMotion:
    """A robot motion: T frames of root pose (world frame) and nj joint angles, names in column order.

    `times` (T,) s strictly increasing; `p_world_root` (T, 3) m; `quat_world_root_xyzw` (T, 4) unit,
    scalar last (normalised here); `joint_angles` (T, nj) rad; `source` names the file in messages;
    `frame_rate_hz` the file's nominal fps (None: derived from `times`).
    """

    times: np.ndarray
    p_world_root: np.ndarray
    quat_world_root_xyzw: np.ndarray
    joint_names: tuple[str, ...]
    joint_angles: np.ndarray
    source: str = "<in memory>"
    frame_rate_hz: float | None = field(default=None)

    def __post_init__(self) -> None:
        self.source = src = str(self.source) or "<in memory>"
        self.joint_names = tuple(str(n) for n in self.joint_names)
        keys = ("times", "p_world_root", "quat_world_root_xyzw", "joint_angles")
        try:
            arrays = {k: np.asarray(getattr(self, k), dtype=np.float64) for k in keys}
        except (TypeError, ValueError) as exc:
            raise MocapFormatError(f"{src}: the motion's arrays must be numeric ({exc})") from None
        times = arrays["times"]
        t, nj = (times.shape[0] if times.ndim == 1 else 0), len(self.joint_names)
        if t < 1:
            raise MocapFormatError(f"{src}: times must have shape (T,) with T >= 1, got {times.shape}")
        for key, shape in zip(keys, ((t,), (t, 3), (t, 4), (t, nj)), strict=True):
            if arrays[key].shape != shape:
                found = arrays[key].shape
                raise MocapFormatError(f"{src}: {key} has shape {found}, expected {shape} ({nj} joint names)")
        bad_rows = {k: np.argwhere(~np.isfinite(a)) for k, a in arrays.items()}
        first = {k: int(b[0][0]) for k, b in bad_rows.items() if b.size}
        if first:
            key = min(first, key=first.__getitem__)
            raise MocapFormatError(f"{src}: frame {first[key]}: non-finite value in {key} (NaN/inf)")
        step = np.flatnonzero(np.diff(times) <= 0)
        if step.size:
            k = int(step[0]) + 1
            raise MocapFormatError(
                f"{src}: frame {k}: times must be strictly increasing, got {times[k - 1]!r} then {times[k]!r}"
            )
        dups = sorted({n for n in self.joint_names if self.joint_names.count(n) > 1})
        if dups:
            raise MocapFormatError(f"{src}: duplicate joint names {dups}; each joint must appear once")
        q = arrays["quat_world_root_xyzw"]
        norm = np.linalg.norm(q, axis=1)
        bad = np.flatnonzero((norm < 0.5) | (norm > 1.5))
        if bad.size:
            k = int(bad[0])
            raise MocapFormatError(
                f"{src}: frame {k}: root quaternion {q[k].tolist()} has norm {norm[k]:.6g}, outside "
                "[0.5, 1.5] (corrupt); expected a unit quaternion x, y, z, w"
            )
        off = np.abs(norm - 1.0) > _UNIT_TOL
        q = np.where(off[:, None], q / norm[:, None], q) if off.any() else q
        if self.frame_rate_hz is not None:
            self.frame_rate_hz = fps = _fps_value(src, self.frame_rate_hz)
            if t > 1 and not np.allclose(np.diff(times), 1.0 / fps, rtol=1e-6, atol=0.0):
                raise MocapFormatError(f"{src}: times are not spaced 1/fps apart (fps = {fps:g})")
        self.times, self.p_world_root = times, arrays["p_world_root"]
        self.quat_world_root_xyzw, self.joint_angles = q, arrays["joint_angles"]

    @property
    def fps(self) -> float | None:
        """Frame rate [Hz]: the file's nominal fps, else 1/Δt when `times` are uniform, else None."""
        if self.frame_rate_hz is not None:
            return self.frame_rate_hz
        dt = np.diff(self.times)
        if dt.size and np.allclose(dt, dt.mean(), rtol=1e-9, atol=0.0):
            return float(1.0 / dt.mean())
        return None

    def in_robot_order(self, joint_names_of_robot: Sequence[str], *, allow_extra: bool = False) -> np.ndarray:
        """Joint angles (T, n_robot) rad with columns in the robot's joint order, matched by name.

        A robot joint the motion lacks is a ConfigError; so is a motion joint the robot lacks, unless
        `allow_extra` (then it is dropped).
        """
        robot = [str(n) for n in joint_names_of_robot]
        index = {n: i for i, n in enumerate(self.joint_names)}
        missing = [n for n in robot if n not in index]
        if missing:
            raise ConfigError(
                f"{self.source}: the robot's joints {missing} are not in the motion; the motion has "
                f"joints {list(self.joint_names)}"
            )
        robot_set = set(robot)
        extra = [n for n in self.joint_names if n not in robot_set]
        if extra and not allow_extra:
            raise ConfigError(
                f"{self.source}: the motion's joints {extra} are not joints of the robot; the robot has "
                f"joints {robot}; pass allow_extra=True to drop them"
            )
        return self.joint_angles[:, [index[n] for n in robot]]


# --- restricted unpickler --------------------------------------------------------------------------


# Taken from numpy itself (numpy 1.x names them numpy.core.*, 2.x numpy._core.*).  All are C functions
# and types, which a pickle's BUILD cannot modify.  dict, list, tuple, str, numbers and None are opcodes.
_ALLOWED: dict[tuple[str, str], Any] = {("numpy", "ndarray"): np.ndarray, ("numpy", "dtype"): np.dtype}
for _core in ("numpy.core", "numpy._core"):
    _ALLOWED[(f"{_core}.multiarray", "_reconstruct")] = np.ndarray((0,)).__reduce__()[0]
    _ALLOWED[(f"{_core}.multiarray", "scalar")] = np.float64(0.0).__reduce__()[0]
    _ALLOWED[(f"{_core}.numeric", "_frombuffer")] = np.zeros(1).__reduce_ex__(5)[0]  # protocol 5
#: What protocols 0-2 use for bytes; refused too (bytes(n) allocates n bytes), with a hint.
_OLD_PROTOCOL = {("_codecs", "encode"), ("__builtin__", "bytes"), ("builtins", "bytes")}


class _GmrUnpickler(pickle.Unpickler):
    """Unpickler that resolves only the globals of `_ALLOWED`; anything else is refused, never called."""

    def __init__(self, file: io.BufferedIOBase, name: str) -> None:
        super().__init__(file)
        self._name = name

    def find_class(self, module: str, name: str) -> Any:
        found = _ALLOWED.get((module, name))
        if found is None:
            hint = (
                " (pickle protocol 0-2; re-save with protocol 4)" if (module, name) in _OLD_PROTOCOL else ""
            )
            raise MocapFormatError(
                f"refusing to load {module}.{name} from {self._name}: a GMR motion pickle holds only "
                f"dicts, lists, strings, numbers, None and numpy arrays{hint}"
            )
        return found


# --- readers ---------------------------------------------------------------------------------------


def _check_file(p: Path) -> None:
    if not p.is_file():
        raise MocapFormatError(f"{p}: file not found (or not a regular file)")
    size = p.stat().st_size
    if size == 0:
        raise MocapFormatError(f"{p.name}: empty file (0 bytes)")
    if size > MAX_FILE_BYTES:
        raise MocapFormatError(f"{p.name}: file is {size} bytes, larger than the limit of {MAX_FILE_BYTES}")


def _numeric(name: str, key: str, value: Any, shape: tuple[int | None, ...], text: str) -> np.ndarray:
    """`value` as a numeric array of `shape` (None: any length); `text` is the shape for messages."""
    try:
        arr = np.asarray(value) if isinstance(value, np.ndarray | list | tuple) else None
    except ValueError:  # a ragged list
        arr = None
    if arr is None or arr.dtype.kind not in "fiu":
        kind = f"dtype {arr.dtype}" if arr is not None else type(value).__name__
        raise MocapFormatError(f"{name}: {key!r} must be a numeric array {text}, got {kind}")
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        raise MocapFormatError(f"{name}: {key!r} has shape {arr.shape}, expected {text}")
    return arr


def _fps_value(name: str, value: Any) -> float:
    v = value.item() if isinstance(value, np.ndarray) and value.shape == () else value
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating) or not 0 < v < np.inf:
        raise MocapFormatError(
            f"{name}: 'fps' must be a finite number > 0 (frames per second), got {value!r}"
        )
    return float(v)


def _sidecar_names(p: Path) -> tuple[str, ...] | None:
    side = p.with_suffix(".json")
    if not side.is_file():
        return None
    try:
        names = json.loads(side.read_text(encoding="utf-8")).get("dof_names")
    except (ValueError, AttributeError, OSError) as exc:
        raise MocapFormatError(f"{side.name}: not a readable JSON sidecar object ({exc})") from None
    if names is None:
        return None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise MocapFormatError(f"{side.name}: 'dof_names' must be a list of strings, got {names!r}")
    return tuple(names)


def _pick(name: str, what: str, given: Any, in_file: Any) -> Any:
    """The argument, else the file's value; both given and different is an error."""
    if given is not None and in_file is not None and given != in_file:
        raise MocapFormatError(
            f"{name}: {what} {given!r} passed, but the file says {in_file!r}; pass None to use the file's"
        )
    return in_file if given is None else given


def _from_gmr(
    name: str, p: Path, data: Any, joint_names: Any, fps: float | None, extra: tuple[str, ...]
) -> RobotMotion:
    """A RobotMotion from the GMR dict `data` (pickle or npz), with the checks of the module docstring."""
    allowed = _REQUIRED + _OPTIONAL + extra
    if not isinstance(data, dict):
        raise MocapFormatError(
            f"{name}: a GMR motion is a dict with keys {list(allowed)}, got {type(data).__name__}"
        )
    for key in data:
        if key not in allowed:
            raise MocapFormatError(f"{name}: unexpected key {key!r}; expected keys {list(allowed)}")
    for key in _REQUIRED if "times" not in data else _REQUIRED[1:]:
        if key not in data:
            raise MocapFormatError(f"{name}: missing key {key!r}; expected keys {list(allowed)}")
    root = _numeric(name, "root_pos", data["root_pos"], (None, 3), "(T, 3)")
    t = root.shape[0]
    rot = _numeric(name, "root_rot", data["root_rot"], (t, 4), f"({t}, 4) (T, 4: x, y, z, w)")
    dof = _numeric(name, "dof_pos", data["dof_pos"], (t, None), f"({t}, n_joints) (T, n_joints)")
    body = data.get("local_body_pos")
    if body is not None:
        body = _numeric(name, "local_body_pos", body, (t, None, 3), f"({t}, n_bodies, 3)")
    links = data.get("link_body_list")
    if links is not None and (
        not isinstance(links, list | np.ndarray) or body is None or len(links) != body.shape[1]
    ):
        raise MocapFormatError(f"{name}: 'link_body_list' must list one name per body of local_body_pos")
    file_fps = _fps_value(name, data["fps"]) if data.get("fps") is not None else None
    rate = _pick(name, "fps", None if fps is None else _fps_value(name, fps), file_fps)
    names_in_file = data.get("joint_names")
    if names_in_file is not None:
        if names_in_file.dtype.kind != "U":
            raise MocapFormatError(f"{name}: 'joint_names' must be strings, got dtype {names_in_file.dtype}")
        names_in_file = tuple(str(n) for n in names_in_file.reshape(-1))
    given = None if joint_names is None else tuple(str(n) for n in joint_names)
    names = _pick(name, "joint_names", given, names_in_file)
    names = _sidecar_names(p) if names is None else names
    if names is None:
        raise MocapFormatError(
            f"{name}: the file holds no joint names (dof_pos columns follow the robot model's joint order); "
            f"pass joint_names=, or put {p.with_suffix('.json').name} with 'dof_names' next to it"
        )
    if len(names) != dof.shape[1]:
        raise MocapFormatError(f"{name}: {len(names)} joint names for {dof.shape[1]} columns of 'dof_pos'")
    if "times" in data:
        times = _numeric(name, "times", data["times"], (t,), f"({t},)")
    elif rate is not None:
        times = np.arange(t) / rate
    else:
        raise MocapFormatError(f"{name}: needs 'fps' or 'times'; pass fps=")
    return RobotMotion(times, root, rot, names, dof, source=name, frame_rate_hz=rate)


def _read_pickle(p: Path, joint_names: Any, fps: float | None) -> RobotMotion:
    with p.open("rb") as fh:
        try:
            data = _GmrUnpickler(fh, p.name).load()
        except MocapFormatError:
            raise
        except Exception as exc:  # anything a corrupt pickle makes the allowed constructors raise
            raise MocapFormatError(
                f"{p.name}: not a readable GMR pickle ({type(exc).__name__}: {exc})"
            ) from None
    return _from_gmr(p.name, p, data, joint_names, fps, ())


def _read_npz(p: Path, joint_names: Any, fps: float | None) -> RobotMotion:
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise MocapFormatError(f"{p.name}: not a readable pickle-free NPZ archive ({exc})") from None
    return _from_gmr(p.name, p, data, joint_names, fps, _NPZ_EXTRA)


def _read_csv(p: Path, joint_names: Any, fps: float | None) -> RobotMotion:
    name = p.name
    lines = read_text(p).splitlines()
    header: dict[str, str] = {}
    if lines and lines[0].startswith("#") and "=" in lines[0]:
        for item in lines[0][1:].split(";"):
            key, eq, value = item.partition("=")
            if key.strip() not in ("fps", "joints") or not eq:
                raise MocapFormatError(
                    f"{name}: line 1: bad header item {item.strip()!r}; expected '# fps=30; joints=a,b,...'"
                )
            header[key.strip()] = value.strip()
    joints = header.get("joints")
    file_names = None if joints is None else tuple(n.strip() for n in joints.split(",") if n.strip())
    given = None if joint_names is None else tuple(str(n) for n in joint_names)
    names = _pick(name, "joint_names", given, file_names)
    try:
        file_fps = float(header["fps"]) if "fps" in header else None
    except ValueError:
        raise MocapFormatError(f"{name}: line 1: fps={header['fps']!r} is not a number") from None
    rate = _pick(name, "fps", fps, file_fps)
    if names is None or rate is None:
        raise MocapFormatError(
            f"{name}: a CSV without the header '# fps=...; joints=...' needs joint_names= (the joint "
            "columns after x, y, z, qx, qy, qz, qw) and fps="
        )
    rows = [
        (i, ln.replace(",", " ")) for i, ln in enumerate(lines, 1) if ln.strip() and ln.lstrip()[0] != "#"
    ]
    what = f"x, y, z, qx, qy, qz, qw and {len(names)} joint angles"
    if not rows:
        raise MocapFormatError(f"{name}: no frame lines; expected lines of {what}")
    arr = parse_rows(name, [r for _, r in rows], [i for i, _ in rows], 7 + len(names), what)
    times = np.arange(arr.shape[0]) / _fps_value(name, rate)
    return RobotMotion(times, arr[:, :3], arr[:, 3:7], names, arr[:, 7:], source=name, frame_rate_hz=rate)


_READERS: dict[str, Callable[[Path, Any, float | None], RobotMotion]] = {".pkl": _read_pickle}
_READERS.update({".pickle": _read_pickle, ".npz": _read_npz, ".csv": _read_csv})


def _suffix(p: Path, verb: str) -> str:
    s = p.suffix.lower()
    if s not in SUFFIXES:
        raise MocapFormatError(
            f"{p.name}: cannot {verb} a robot motion with suffix {p.suffix!r}; valid suffixes: {_VALID}"
        )
    return s


def load_robot_motion(
    path: str | Path, joint_names: Sequence[str] | None = None, fps: float | None = None
) -> RobotMotion:
    """Read a robot motion file (GMR ``.pkl``, ``.npz``, ``.csv``; see the module docstring).

    `joint_names`: the `dof_pos` / CSV column names when the file has none; `fps` [Hz] for a CSV
    without header.  Either, if the file also states it, must agree with the file.
    """
    p = Path(path)
    reader = _READERS[_suffix(p, "read")]
    _check_file(p)
    return reader(p, joint_names, fps)


# --- writers ---------------------------------------------------------------------------------------


def _uniform_fps(motion: RobotMotion, p: Path) -> int | float:
    """The fps to write (an int when whole, as GMR writes it); times must be arange(T) / fps."""
    fps = motion.fps
    if fps is None or not np.allclose(motion.times, np.arange(len(motion.times)) / fps, rtol=0.0, atol=1e-9):
        raise MocapFormatError(
            f"{p.name}: {p.suffix} stores only fps, but the times of {motion.source} are not arange(T) / fps; "
            "write .npz, which stores the times"
        )
    return int(fps) if float(fps).is_integer() else float(fps)


def save_robot_motion(motion: RobotMotion, path: str | Path) -> None:
    """Write `motion` as ``.npz``, ``.csv`` or ``.pkl``/``.pickle`` (GMR's dict), chosen by suffix.

    A pickle gets the sidecar ``<stem>.json`` (``dof_names``, ``fps``) next to it, replacing any there.
    """
    p = Path(path)
    suffix = _suffix(p, "write")
    arrays: dict[str, Any] = {"root_pos": motion.p_world_root, "root_rot": motion.quat_world_root_xyzw}
    arrays["dof_pos"] = motion.joint_angles
    if suffix == ".npz":
        fps = motion.fps
        if fps is not None:  # 0-d int64 when whole, as in the GMR-derived archives
            arrays["fps"] = np.asarray(int(fps) if fps.is_integer() else fps)
        arrays["joint_names"] = np.array(motion.joint_names, dtype=str).reshape(-1)
        with p.open("wb") as fh:
            np.savez(fh, times=motion.times, **arrays)
        return
    fps_out = _uniform_fps(motion, p)
    if suffix == ".csv":
        bad = [n for n in motion.joint_names if any(c in n for c in ",;\n\r") or n != n.strip() or not n]
        if bad:
            raise MocapFormatError(f"{p.name}: joint names {bad} cannot go in a CSV header (, ; newline)")
        rows = np.hstack([motion.p_world_root, motion.quat_world_root_xyzw, motion.joint_angles])
        out = [f"# fps={format(fps_out, '.17g')}; joints={','.join(motion.joint_names)}"]
        out += [",".join(format(x, ".17g") for x in row) for row in rows.tolist()]
        p.write_text("\n".join(out) + "\n", encoding="utf-8")
        return
    data = {"fps": fps_out, **arrays, "local_body_pos": None, "link_body_list": None}
    with p.open("wb") as fh:
        pickle.dump(data, fh, protocol=4)
    side = {"pickle_file": p.name, "fps": fps_out, "dof_names": motion.joint_names}
    p.with_suffix(".json").write_text(json.dumps(side, indent=1) + "\n", encoding="utf-8")
