"""`load_motion`: one entry point for every mocap file format, plus the plain NPZ reader.

Formats (``format=`` names) and how they are recognised from the file name:

==========  ==============================================  ===========================
name        content                                         file names
==========  ==============================================  ===========================
bvh         Biovision hierarchy (`wbc.mocap.bvh`)            ``*.bvh``
ntu         NTU RGB+D Kinect v2 skeleton                     ``*.skeleton``
utkinect    UTKinect-Action3D joints                         ``joints_*.txt``
msr         MSR Action3D real-world skeleton                 ``*_skeleton3D.txt``, ``*skeleton*.txt``
npz         NumPy archive (``positions, names, times|rate``)  ``*.npz``
==========  ==============================================  ===========================

Other ``*.txt`` files are sniffed: 61 numbers on the first line means UTKinect, 4 means MSR.

The NPZ format: ``positions`` (T, J, 3) float metres, ``names`` (J,) str (canonical names, or
Kinect v1/v2 names), and ``times`` (T,) s or a scalar ``rate`` Hz.  Optional: ``confidence``
(T, J), ``valid`` (T,), ``source`` (str), ``up`` (``"z"``, default, or ``"y"`` for Y-up data in
which case ``(x, y, z) -> (z, x, y)``).  It is normalised to the world frame like every source
(idempotent for data already in it).
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from wbc.errors import MocapFormatError
from wbc.mocap.bvh import load_bvh
from wbc.mocap.kinect import KINECT_V1_JOINTS, KINECT_V2_JOINTS, NTU_MAP, load_msr, load_ntu, load_utkinect
from wbc.mocap.skeleton import JOINTS, OPTIONAL_JOINTS, Skeleton, normalize_world

FORMATS: tuple[str, ...] = ("bvh", "ntu", "utkinect", "msr", "npz")

_ALIASES: dict[str, str] = {}
for _i, _n in enumerate(KINECT_V1_JOINTS):
    _ALIASES[_n.lower()] = JOINTS[_i]
for _canon, _k in NTU_MAP.items():
    _ALIASES[KINECT_V2_JOINTS[_k].lower()] = _canon
_ALIASES.update({"hip_center": "pelvis", "hips": "pelvis", "chest": "spine"})


def load_npz(path: str | Path, scale: float | None = None, *, normalize: bool = True) -> Skeleton:
    """Read a plain NPZ motion (see the module docstring); `scale` multiplies the positions."""
    p = Path(path)
    name = p.name
    if not p.is_file():
        raise MocapFormatError(f"{p}: file not found")
    if p.stat().st_size == 0:
        raise MocapFormatError(f"{name}: empty file (0 bytes)")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise MocapFormatError(f"{name}: not a readable NPZ archive ({exc})") from None
    for key in ("positions", "names"):
        if key not in arrays:
            raise MocapFormatError(f"{name}: missing array {key!r}; the archive has {sorted(arrays)}")
    pos = np.asarray(arrays["positions"])
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] < 1:
        raise MocapFormatError(f"{name}: 'positions' must be (T, J, 3) with T >= 1, got {pos.shape}")
    if not np.issubdtype(pos.dtype, np.number):
        raise MocapFormatError(f"{name}: 'positions' must be numeric, got dtype {pos.dtype}")
    pos = pos.astype(np.float64)
    bad = np.argwhere(~np.isfinite(pos))
    if bad.size:
        raise MocapFormatError(f"{name}: frame {bad[0][0]}: non-finite position (joint {bad[0][1]})")
    raw_names = [str(n) for n in np.asarray(arrays["names"]).reshape(-1)]
    if len(raw_names) != pos.shape[1]:
        raise MocapFormatError(f"{name}: {len(raw_names)} names for {pos.shape[1]} joints")
    canon: list[str | None] = []
    for n in raw_names:
        c = n if n in JOINTS else _ALIASES.get(n.lower())
        canon.append(c)
    keep = [i for i, c in enumerate(canon) if c is not None]
    mapped: list[str] = [c for c in canon if c is not None]
    missing = [j for j in JOINTS if j not in mapped and j not in OPTIONAL_JOINTS]
    if missing:
        raise MocapFormatError(
            f"{name}: cannot find required joints {missing}; expected canonical names {list(JOINTS)} "
            f"(or Kinect names); the file has {raw_names}"
        )
    if len(set(mapped)) != len(mapped):
        raise MocapFormatError(f"{name}: several names map to the same canonical joint: {raw_names}")
    pos = pos[:, keep]
    t = pos.shape[0]
    if "times" in arrays:
        times = np.asarray(arrays["times"], dtype=np.float64).reshape(-1)
        if times.shape != (t,):
            raise MocapFormatError(f"{name}: 'times' has shape {times.shape}, expected ({t},)")
        if not np.all(np.isfinite(times)) or (t > 1 and not np.all(np.diff(times) > 0)):
            k = (
                int(np.argmax(~np.isfinite(times)))
                if not np.all(np.isfinite(times))
                else int(np.flatnonzero(np.diff(times) <= 0)[0] + 1)
            )
            raise MocapFormatError(f"{name}: frame {k}: 'times' must be finite and strictly increasing")
        rate = None
    elif "rate" in arrays:
        rate = float(np.asarray(arrays["rate"]).reshape(-1)[0])
        if not np.isfinite(rate) or rate <= 0:
            raise MocapFormatError(f"{name}: 'rate' must be a positive number, got {rate}")
        times = np.arange(t) / rate
    else:
        raise MocapFormatError(f"{name}: needs 'times' (T,) or 'rate'; the archive has {sorted(arrays)}")
    up = str(arrays["up"]) if "up" in arrays else "z"
    if up not in ("y", "z"):
        raise MocapFormatError(f"{name}: 'up' must be 'y' or 'z', got {up!r}")
    if up == "y":
        pos = pos[..., [2, 0, 1]]
    if scale is not None:
        pos = pos * float(scale)
    valid = np.asarray(arrays["valid"], dtype=bool).reshape(-1) if "valid" in arrays else None
    conf = np.asarray(arrays["confidence"], dtype=np.float64)[:, keep] if "confidence" in arrays else None
    meta: dict[str, Any] = {"format": "npz"}
    if rate is not None:
        meta["rate"] = rate
    if normalize:
        pos, info = normalize_world(pos, tuple(mapped), times, valid=valid, floor="keep")
        meta["world"] = info
    source = str(arrays["source"]) if "source" in arrays else name
    meta["file"] = name
    return Skeleton(tuple(mapped), pos, times, source=source or name, valid=valid, confidence=conf, meta=meta)


_READERS: dict[str, Callable[..., Skeleton]] = {
    "bvh": load_bvh,
    "ntu": load_ntu,
    "utkinect": load_utkinect,
    "msr": load_msr,
    "npz": load_npz,
}


def detect_format(path: str | Path) -> str:
    """Format name from the file name (and, for ambiguous ``.txt`` files, the first line)."""
    p = Path(path)
    low = p.name.lower()
    suffix = p.suffix.lower()
    if suffix == ".bvh":
        return "bvh"
    if suffix == ".skeleton":
        return "ntu"
    if suffix == ".npz":
        return "npz"
    if suffix == ".txt":
        if low.startswith("joints_"):
            return "utkinect"
        if "skeleton" in low:
            return "msr"
        if p.is_file():
            with p.open("rb") as fh:
                head = fh.read(4096).decode("latin-1").splitlines()
            first = next((ln for ln in head if ln.strip()), "")
            n = len(first.split())
            if n == 61:
                return "utkinect"
            if n == 4:
                return "msr"
        raise MocapFormatError(
            f"{p.name}: cannot tell the format of this .txt file (UTKinect rows have 61 numbers, "
            f"MSR rows 4); pass format= one of {list(FORMATS)}"
        )
    raise MocapFormatError(
        f"{p.name}: unknown mocap file extension {p.suffix!r}; valid formats: "
        f"bvh (.bvh), ntu (.skeleton), utkinect (joints_*.txt), msr (*_skeleton3D.txt), npz (.npz); "
        f"or pass format= one of {list(FORMATS)}"
    )


def load_motion(
    path: str | Path, format: str | None = None, scale: float | str | None = None, **kwargs: Any
) -> Skeleton:
    """Load any supported mocap file into a `Skeleton` (world frame, metres).

    `format`: one of `FORMATS`, default from the file name.  `scale`: metres per file unit (BVH
    also accepts ``"m" "cm" "mm" "inch" "cmu"``; default: detected for BVH, 1 for the others).
    Extra keyword arguments go to the format's reader (e.g. ``drop_tpose=False`` for BVH,
    ``body="..."`` for NTU, ``level=False`` for the Kinect formats).
    """
    fmt = detect_format(path) if format is None else str(format).lower()
    if fmt not in _READERS:
        raise MocapFormatError(
            f"{Path(path).name}: unknown format {format!r}; valid formats: {list(FORMATS)}"
        )
    if fmt != "bvh" and isinstance(scale, str):
        raise MocapFormatError(f"{Path(path).name}: unit names are only for BVH; pass a number for {fmt}")
    return _READERS[fmt](path, scale, **kwargs)
