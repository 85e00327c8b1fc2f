"""Bad input: every case raises MocapFormatError naming the file and the line or frame."""

from __future__ import annotations

import time
import tracemalloc

import numpy as np
import pytest
from mocap_helpers import make_bvh, mini_channel_count

from wbc.errors import MocapFormatError, WbcError
from wbc.mocap import load_motion


def _w(tmp_path, name: str, data: str | bytes):
    p = tmp_path / name
    p.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return p


def _motion_line(text: str, k: int) -> int:
    """1-based line number of motion row k in a make_bvh text."""
    lines = text.splitlines()
    return lines.index("MOTION") + 4 + k


def test_error_is_a_wbc_error() -> None:
    assert issubclass(MocapFormatError, WbcError)


@pytest.mark.parametrize("ext", ["bvh", "skeleton", "txt", "npz"])
def test_empty_file(tmp_path, ext: str) -> None:
    name = f"joints_empty.{ext}" if ext == "txt" else f"empty.{ext}"
    with pytest.raises(MocapFormatError, match=rf"{name}: empty file"):
        load_motion(_w(tmp_path, name, b""))


def test_whitespace_only(tmp_path) -> None:
    with pytest.raises(MocapFormatError, match=r"blank.bvh: empty file \(only whitespace\)"):
        load_motion(_w(tmp_path, "blank.bvh", "  \n\r\n\t\n"))


def test_missing_file(tmp_path) -> None:
    with pytest.raises(MocapFormatError, match="nothere.bvh: file not found"):
        load_motion(tmp_path / "nothere.bvh")


@pytest.mark.parametrize("fraction", [0.05, 0.2, 0.5, 0.77, 0.95])
def test_truncated_hierarchy(tmp_path, fraction: float) -> None:
    text = make_bvh()
    header = text[: text.index("MOTION")]
    for cut in (header[: int(fraction * len(header))], text[: text.index("RightHip")]):
        with pytest.raises(
            MocapFormatError, match=r"cut.bvh: line \d+: truncated hierarchy: the file ends inside"
        ):
            load_motion(_w(tmp_path, "cut.bvh", cut))


def test_missing_motion_section(tmp_path) -> None:
    text = make_bvh()
    head = text[: text.index("MOTION")]
    with pytest.raises(MocapFormatError, match=r"nomotion.bvh: line \d+: truncated file: no MOTION section"):
        load_motion(_w(tmp_path, "nomotion.bvh", head))


def test_not_a_bvh(tmp_path) -> None:
    with pytest.raises(MocapFormatError, match=r"x.bvh: line 1: not a BVH file: expected 'HIERARCHY'"):
        load_motion(_w(tmp_path, "x.bvh", "hello world\n1 2 3\n"))


def test_motion_line_with_wrong_value_count(tmp_path) -> None:
    text = make_bvh(frames=5)
    lines = text.splitlines()
    k = _motion_line(text, 3)
    lines[k - 1] = " ".join(lines[k - 1].split()[:-1])
    m = mini_channel_count()
    with pytest.raises(MocapFormatError, match=rf"short.bvh: line {k}: got {m - 1} values, expected {m}"):
        load_motion(_w(tmp_path, "short.bvh", "\n".join(lines) + "\n"))
    lines[k - 1] += " 1.0 2.0"
    with pytest.raises(MocapFormatError, match=rf"long.bvh: line {k}: got {m + 1} values, expected {m}"):
        load_motion(_w(tmp_path, "long.bvh", "\n".join(lines) + "\n"))


@pytest.mark.parametrize("token", ["nan", "NaN", "inf", "-Infinity"])
def test_non_finite_values(tmp_path, token: str) -> None:
    text = make_bvh(frames=4)
    lines = text.splitlines()
    k = _motion_line(text, 2)
    vals = lines[k - 1].split()
    vals[7] = token
    lines[k - 1] = " ".join(vals)
    with pytest.raises(MocapFormatError, match=rf"nan.bvh: line {k}: value 8 is '{token}' \(non-finite"):
        load_motion(_w(tmp_path, "nan.bvh", "\n".join(lines)))


def test_non_number_token(tmp_path) -> None:
    text = make_bvh(frames=4)
    lines = text.splitlines()
    k = _motion_line(text, 1)
    vals = lines[k - 1].split()
    vals[2] = "1.2.3"
    lines[k - 1] = " ".join(vals)
    with pytest.raises(MocapFormatError, match=rf"word.bvh: line {k}: value 3 '1.2.3' is not a number"):
        load_motion(_w(tmp_path, "word.bvh", "\n".join(lines)))


def test_unknown_joint_names(tmp_path) -> None:
    rename = {"LeftElbow": "Bone07", "RightElbow": "Bone11", "LeftKnee": "Bone14", "RightKnee": "Bone18"}
    with pytest.raises(MocapFormatError) as info:
        load_motion(_w(tmp_path, "odd.bvh", make_bvh(rename=rename)))
    msg = str(info.value)
    assert "odd.bvh: cannot map joints to the canonical skeleton" in msg
    assert "missing ['left_elbow', 'right_elbow', 'left_knee', 'right_knee']" in msg
    assert "tried ['leftelbow'" in msg  # what was expected
    assert "'Bone07'" in msg and "'Hips'" in msg  # what the file has


def test_header_claiming_a_billion_frames(tmp_path) -> None:
    text = make_bvh(frames=5, claimed_frames=10**9)
    path = _w(tmp_path, "huge.bvh", text)
    tracemalloc.start()
    t0 = time.perf_counter()
    with pytest.raises(
        MocapFormatError, match=r"huge.bvh: line \d+: header claims 1000000000 frames but the file has only 5"
    ):
        load_motion(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 20e6 and time.perf_counter() - t0 < 2.0  # nothing sized by the claim
    with pytest.warns(UserWarning, match="loading 5 frames"):
        sk = load_motion(path, allow_truncated=True)
    assert sk.n_frames == 5


def test_bad_frame_header(tmp_path) -> None:
    text = make_bvh(frames=3)
    with pytest.raises(MocapFormatError, match=r"dt.bvh: line \d+: frame time '0' must be a positive number"):
        load_motion(_w(tmp_path, "dt.bvh", text.replace("Frame Time: 0.01", "Frame Time: 0")))
    with pytest.raises(MocapFormatError, match=r"fr.bvh: line \d+: frame count 'lots' is not an integer"):
        load_motion(_w(tmp_path, "fr.bvh", text.replace("Frames: 3", "Frames: lots")))
    with pytest.raises(MocapFormatError, match=r"nodata.bvh: line \d+: no motion data"):
        load_motion(_w(tmp_path, "nodata.bvh", text[: text.index("Frame Time")] + "Frame Time: 0.01\n"))


def test_binary_file(tmp_path) -> None:
    data = make_bvh().encode()[:300] + b"\x00\x01\x02binary" + bytes(range(256))
    with pytest.raises(MocapFormatError, match=r"bin.bvh: line \d+: binary data \(byte 0x00 at offset 300\)"):
        load_motion(_w(tmp_path, "bin.bvh", data))


def test_undecodable_file(tmp_path) -> None:
    data = (
        make_bvh().encode()[:200]
        + np.random.default_rng(0).integers(0x80, 0xFF, 4000, dtype=np.uint8).tobytes()
    )
    with pytest.raises(MocapFormatError, match=r"latin.bvh: line \d+: undecodable text"):
        load_motion(_w(tmp_path, "latin.bvh", data))


def test_unknown_extension_lists_formats(tmp_path) -> None:
    p = _w(tmp_path, "motion.fbx", "Kaydara FBX")
    with pytest.raises(
        MocapFormatError, match=r"motion.fbx: unknown mocap file extension '.fbx'; valid formats: bvh"
    ):
        load_motion(p)
    with pytest.raises(
        MocapFormatError, match=r"unknown format 'c3d'; valid formats: \['bvh', 'ntu', 'utkinect'"
    ):
        load_motion(p, format="c3d")
    txt = _w(tmp_path, "notes.txt", "a b c\n")
    with pytest.raises(MocapFormatError, match="cannot tell the format of this .txt file"):
        load_motion(txt)


def test_bad_unit_name(tmp_path) -> None:
    with pytest.raises(
        MocapFormatError, match=r"unknown unit 'furlong'; valid: \['cm', 'cmu', 'inch', 'm', 'mm'\]"
    ):
        load_motion(_w(tmp_path, "u.bvh", make_bvh()), scale="furlong")


# --------------------------------------------------------------------------- the Kinect text formats
def _ntu_text(frames: int = 3, joints: int = 25, bodies: int = 1) -> str:
    rng = np.random.default_rng(1)
    out = [str(frames)]
    for _ in range(frames):
        out.append(str(bodies))
        for b in range(bodies):
            out.append(f"7205759403793203{b} 0 0 0 0 0 0 0.1 0.1 2")
            out.append(str(joints))
            for _ in range(joints):
                xyz = rng.normal(0, 0.3, 3) + [0, 0, 2.5]
                out.append(" ".join(f"{v:.5f}" for v in xyz) + " 1 1 1 1 0 0 0 0 2")
    return "\r\n".join(out) + "\r\n"


def test_ntu_truncated_and_wrong_counts(tmp_path) -> None:
    text = _ntu_text(frames=3)
    lines = text.split("\r\n")
    with pytest.raises(MocapFormatError, match=r"cut.skeleton: line \d+: truncated file"):
        load_motion(_w(tmp_path, "cut.skeleton", "\r\n".join(lines[:40])))
    with pytest.raises(
        MocapFormatError,
        match=r"huge.skeleton: line \d+: truncated file: header \(line 1\) claims 1000000000 frames",
    ):
        load_motion(_w(tmp_path, "huge.skeleton", "1000000000" + text[1:]))
    with pytest.raises(
        MocapFormatError, match=r"j24.skeleton: line 4: frame 0 body \S+ has 24 joints, expected 25"
    ):
        load_motion(_w(tmp_path, "j24.skeleton", _ntu_text(joints=24)))
    bad = lines.copy()
    bad[10] = bad[10] + " 7"
    with pytest.raises(MocapFormatError, match=r"v13.skeleton: line 11: got 13 values, expected 12"):
        load_motion(_w(tmp_path, "v13.skeleton", "\r\n".join(bad)))


def test_ntu_picks_the_main_body(tmp_path) -> None:
    text = _ntu_text(frames=4, bodies=2)
    sk = load_motion(_w(tmp_path, "two.skeleton", text))
    assert sk.meta["bodies"] == ["72057594037932030", "72057594037932031"]
    assert sk.meta["main_body"] == "72057594037932030"


def test_utkinect_wrong_columns_and_bad_frame_numbers(tmp_path) -> None:
    row = "190 " + " ".join(["0.5"] * 60)
    with pytest.raises(MocapFormatError, match=r"joints_x.txt: line 2: got 60 values, expected 61"):
        load_motion(_w(tmp_path, "joints_x.txt", row + "\n" + row[:-4] + "\n"))
    with pytest.raises(
        MocapFormatError, match=r"joints_y.txt: line 1: frame number 190.5 is not a non-negative"
    ):
        load_motion(_w(tmp_path, "joints_y.txt", row.replace("190", "190.5", 1) + "\n"))


def test_msr_nan_and_bad_token(tmp_path) -> None:
    lines = ["0.1 0.2 2.5 1"] * 40
    lines[27] = "0.1 nan 2.5 1"
    with pytest.raises(MocapFormatError, match=r"b_skeleton3D.txt: line 28: value 2 is 'nan' \(non-finite"):
        load_motion(_w(tmp_path, "b_skeleton3D.txt", "\n".join(lines)))
    lines[27] = "0.1 0.2 2.5 x"
    with pytest.raises(MocapFormatError, match=r"c_skeleton3D.txt: line 28: value 4 'x' is not a number"):
        load_motion(_w(tmp_path, "c_skeleton3D.txt", "\n".join(lines)))


def test_msr_not_a_multiple_of_20(tmp_path) -> None:
    lines = "\n".join(["0.1 0.2 2.5 1"] * 30)
    with pytest.raises(
        MocapFormatError, match=r"a_skeleton3D.txt: line 30: 30 joint lines is not a multiple of 20"
    ):
        load_motion(_w(tmp_path, "a_skeleton3D.txt", lines))


# --------------------------------------------------------------------------- NPZ
def test_npz_errors(tmp_path) -> None:
    with pytest.raises(MocapFormatError, match="notzip.npz: not a readable NPZ archive"):
        load_motion(_w(tmp_path, "notzip.npz", b"PK\x03\x04 this is not a zip"))
    p = tmp_path / "nonames.npz"
    np.savez(p, positions=np.zeros((3, 20, 3)))
    with pytest.raises(
        MocapFormatError, match=r"nonames.npz: missing array 'names'; the archive has \['positions'\]"
    ):
        load_motion(p)
    p = tmp_path / "odd.npz"
    np.savez(p, positions=np.zeros((3, 2, 3)), names=np.array(["a", "b"]), rate=30.0)
    with pytest.raises(
        MocapFormatError, match=r"odd.npz: cannot find required joints \['pelvis'.*the file has \['a', 'b'\]"
    ):
        load_motion(p)
    p = tmp_path / "obj.npz"
    np.savez(p, positions=np.zeros((3, 2, 3)), names=np.array(["a", None], dtype=object), rate=30.0)
    with pytest.raises(MocapFormatError, match="obj.npz: not a readable NPZ archive"):
        load_motion(p)
    from wbc.mocap import JOINTS

    pos = np.zeros((3, 20, 3))
    pos[1, 2, 0] = np.inf
    p = tmp_path / "inf.npz"
    np.savez(p, positions=pos, names=np.array(JOINTS), rate=30.0)
    with pytest.raises(MocapFormatError, match=r"inf.npz: frame 1: non-finite position"):
        load_motion(p)
    p = tmp_path / "notime.npz"
    np.savez(p, positions=np.zeros((3, 20, 3)), names=np.array(JOINTS))
    with pytest.raises(MocapFormatError, match=r"notime.npz: needs 'times' \(T,\) or 'rate'"):
        load_motion(p)
