"""Robot motion files (GMR pickle, npz, CSV): the shared GMR output, exact round trips, a safe unpickler."""

from __future__ import annotations

import builtins
import json
import os
import pickle
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import mocap_file

from wbc.config import load_config
from wbc.errors import ConfigError, MocapFormatError
from wbc.mocap.robot_motion import RobotMotion, load_robot_motion, save_robot_motion

STEMS = ("walk1_subject1_unitree_g1", "walk1_subject1_unitree_g1_dataset")
ARRAYS = ("times", "p_world_root", "quat_world_root_xyzw", "joint_angles")


def shared(name: str) -> Path:
    return mocap_file(f"gmr/{name}")


def assert_same(a: RobotMotion, b: RobotMotion) -> None:
    for key in ARRAYS:
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.joint_names == b.joint_names
    assert a.fps == b.fps


def gmr_dict(**change: object) -> dict[str, object]:
    """A GMR-like motion dict (3 frames, 2 joints) with `change` applied."""
    data: dict[str, object] = {
        "fps": 30,
        "root_pos": np.zeros((3, 3)),
        "root_rot": np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)),
        "dof_pos": np.zeros((3, 2)),
        "local_body_pos": None,
        "link_body_list": None,
    }
    data.update(change)
    return data


def write_pickle(path: Path, obj: object) -> Path:
    with path.open("wb") as fh:
        pickle.dump(obj, fh, protocol=4)
    return path


@pytest.mark.parametrize("stem", STEMS)
def test_gmr_pickle_and_its_npz_read_to_the_same_arrays(stem: str) -> None:
    from_pkl = load_robot_motion(shared(f"{stem}.pkl"))
    from_npz = load_robot_motion(shared(f"{stem}.npz"))
    assert_same(from_pkl, from_npz)
    assert from_pkl.joint_angles.shape == (91, 29)
    assert from_pkl.fps == 30.0
    assert np.array_equal(from_pkl.times, np.arange(91) / 30)
    assert from_pkl.source == f"{stem}.pkl"
    # the README's trajectory: the robot walks along world -y, pelvis about 0.8 m up
    np.testing.assert_allclose(from_pkl.p_world_root[0], [1.520, 4.529, 0.813], atol=1e-3)
    np.testing.assert_allclose(from_pkl.p_world_root[-1], [1.522, 2.998, 0.783], atol=1e-3)


def test_gmr_values_are_kept_bit_for_bit() -> None:
    """The restricted unpickler gives the very arrays plain pickle does (unit quaternions not re-normalised)."""
    path = shared("walk1_subject1_unitree_g1.pkl")
    with path.open("rb") as fh:
        raw = pickle.load(fh)  # our own shared fixture, trusted
    motion = load_robot_motion(path)
    assert np.array_equal(motion.p_world_root, raw["root_pos"])
    assert np.array_equal(motion.quat_world_root_xyzw, raw["root_rot"])
    assert np.array_equal(motion.joint_angles, raw["dof_pos"])


def test_in_robot_order_maps_columns_by_name() -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.pkl"))
    g1 = load_config("g1").joints
    for order in (list(g1), list(reversed(g1))):
        q = motion.in_robot_order(order)
        assert q.shape == (91, 29)
        for i, name in enumerate(order):
            assert np.array_equal(q[:, i], motion.joint_angles[:, motion.joint_names.index(name)])


def test_in_robot_order_missing_joint_is_a_config_error() -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.pkl"))
    robot = [*load_config("g1").joints, "tail_joint"]
    message = (
        "walk1_subject1_unitree_g1.pkl: the robot's joints ['tail_joint'] are not in the motion; "
        f"the motion has joints {list(motion.joint_names)}"
    )
    with pytest.raises(ConfigError, match=f"^{re.escape(message)}$"):
        motion.in_robot_order(robot)


def test_in_robot_order_extra_motion_joint_needs_allow_extra() -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.pkl"))
    robot = load_config("g1").joints[:-1]
    dropped = motion.joint_names[-1]
    with pytest.raises(
        ConfigError, match=rf"the motion's joints \['{dropped}'\] are not joints of the robot"
    ):
        motion.in_robot_order(robot)
    with pytest.raises(ConfigError, match="pass allow_extra=True to drop them"):
        motion.in_robot_order(robot)
    assert np.array_equal(motion.in_robot_order(robot, allow_extra=True), motion.joint_angles[:, :-1])


@pytest.mark.parametrize("suffix", [".npz", ".csv", ".pkl"])
def test_round_trip_is_exact(tmp_path: Path, suffix: str) -> None:
    first = load_robot_motion(shared("walk1_subject1_unitree_g1_dataset.pkl"))
    save_robot_motion(first, tmp_path / f"a{suffix}")
    second = load_robot_motion(tmp_path / f"a{suffix}")
    assert_same(first, second)
    assert second.source == f"a{suffix}"
    save_robot_motion(second, tmp_path / f"b{suffix}")
    assert_same(second, load_robot_motion(tmp_path / f"b{suffix}"))
    if suffix != ".npz":  # text and pickle: the same bytes the second time
        assert (tmp_path / f"a{suffix}").read_bytes() == (tmp_path / f"b{suffix}").read_bytes()


def test_csv_layout(tmp_path: Path) -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.npz"))
    save_robot_motion(motion, tmp_path / "m.csv")
    lines = (tmp_path / "m.csv").read_text().splitlines()
    assert lines[0] == f"# fps=30; joints={','.join(motion.joint_names)}"
    assert len(lines) == 1 + 91
    row = [float(v) for v in lines[1].split(",")]
    assert len(row) == 3 + 4 + 29
    assert row[:3] == motion.p_world_root[0].tolist()
    assert row[3:7] == motion.quat_world_root_xyzw[0].tolist()


def test_headerless_csv_needs_joint_names_and_fps(tmp_path: Path) -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.pkl"))
    save_robot_motion(motion, tmp_path / "h.csv")
    text = (tmp_path / "h.csv").read_text()
    (tmp_path / "bare.csv").write_text(text.split("\n", 1)[1])
    with pytest.raises(MocapFormatError, match=r"bare\.csv: a CSV without the header .* needs joint_names="):
        load_robot_motion(tmp_path / "bare.csv")
    bare = load_robot_motion(tmp_path / "bare.csv", joint_names=motion.joint_names, fps=30)
    assert_same(motion, bare)
    with pytest.raises(MocapFormatError, match=r"h\.csv: fps 25\.0 passed, but the file says 30\.0"):
        load_robot_motion(tmp_path / "h.csv", fps=25.0)


def test_written_pickle_is_the_dict_gmr_reads(tmp_path: Path) -> None:
    """GMR's loader does pickle.load and reads these six keys."""
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.npz"))
    save_robot_motion(motion, tmp_path / "m.pkl")
    with (tmp_path / "m.pkl").open("rb") as fh:
        data = pickle.load(fh)  # written by this test
    assert set(data) == {"fps", "root_pos", "root_rot", "dof_pos", "local_body_pos", "link_body_list"}
    assert data["fps"] == 30 and type(data["fps"]) is int
    assert data["local_body_pos"] is None and data["link_body_list"] is None
    assert np.array_equal(data["dof_pos"], motion.joint_angles)


def test_pickle_without_names_needs_joint_names(tmp_path: Path) -> None:
    """No sidecar next to the copy: the pickle alone has no joint names."""
    path = Path(shutil.copy(shared("walk1_subject1_unitree_g1.pkl"), tmp_path / "copy.pkl"))
    with pytest.raises(
        MocapFormatError, match=r"copy\.pkl: the file holds no joint names.*pass joint_names="
    ):
        load_robot_motion(path)
    names = load_config("g1").joints
    assert load_robot_motion(path, joint_names=names).joint_names == tuple(names)
    with pytest.raises(MocapFormatError, match=r"copy\.pkl: 28 joint names for 29 columns of 'dof_pos'"):
        load_robot_motion(path, joint_names=names[:-1])


@pytest.mark.parametrize("protocol", [3, 4, 5])
def test_pickles_of_protocols_3_to_5_and_numpy_scalars_load(tmp_path: Path, protocol: int) -> None:
    rng = np.random.default_rng(protocol)
    data = gmr_dict(fps=np.int64(30), root_pos=rng.normal(size=(3, 3)), dof_pos=rng.normal(size=(3, 2)))
    blob = pickle.dumps(data, protocol=protocol)
    (tmp_path / "p.pkl").write_bytes(blob)
    motion = load_robot_motion(tmp_path / "p.pkl", joint_names=["a", "b"])
    assert np.array_equal(motion.p_world_root, data["root_pos"])
    assert np.array_equal(motion.joint_angles, data["dof_pos"])
    assert motion.fps == 30.0
    if protocol == 3:  # the names numpy 1.x writes (GLOBAL is plain text, no frames, in protocol 3)
        (tmp_path / "old.pkl").write_bytes(blob.replace(b"numpy._core.", b"numpy.core."))
        old = load_robot_motion(tmp_path / "old.pkl", joint_names=["a", "b"])
        assert np.array_equal(old.joint_angles, data["dof_pos"])


@pytest.mark.parametrize("protocol", [0, 1, 2])
def test_pickles_of_protocols_0_to_2_are_refused_with_a_hint(tmp_path: Path, protocol: int) -> None:
    (tmp_path / "old.pkl").write_bytes(pickle.dumps(gmr_dict(), protocol=protocol))
    with pytest.raises(
        MocapFormatError, match=r"refusing to load _codecs\.encode from old\.pkl: .*protocol 4\)$"
    ):
        load_robot_motion(tmp_path / "old.pkl", joint_names=["a", "b"])


def test_written_pickle_gets_a_sidecar_with_the_joint_names(tmp_path: Path) -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.npz"))
    save_robot_motion(motion, tmp_path / "m.pkl")
    side = json.loads((tmp_path / "m.json").read_text())
    assert side["dof_names"] == list(motion.joint_names)
    assert side["fps"] == 30


class _Eval:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return builtins.eval, (f"open({str(self.marker)!r}, 'w').write('ran')",)


class _System(_Eval):
    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


class _Run(_Eval):
    def __reduce__(self):
        return subprocess.run, (["touch", str(self.marker)],)


@pytest.mark.parametrize(
    ("payload", "refused"),
    [(_Eval, r"builtins\.eval"), (_System, r"(posix|nt|os)\.system"), (_Run, r"subprocess\.run")],
)
def test_malicious_pickle_is_refused_and_nothing_runs(tmp_path: Path, payload: type, refused: str) -> None:
    marker = tmp_path / "marker"
    path = write_pickle(tmp_path / "evil.pkl", gmr_dict(root_pos=payload(marker)))
    pattern = f"^refusing to load {refused} from evil\\.pkl: a GMR motion pickle holds only dicts, lists"
    with pytest.raises(MocapFormatError, match=pattern):
        load_robot_motion(path, joint_names=["a", "b"])
    assert not marker.exists()


def test_the_malicious_payload_is_live(tmp_path: Path) -> None:
    """Control: plain pickle.load of the same kind of file does run the code (so the test above means something)."""
    marker = tmp_path / "marker"
    path = write_pickle(tmp_path / "evil.pkl", gmr_dict(root_pos=_Eval(marker)))
    with path.open("rb") as fh:
        pickle.load(fh)  # deliberately unsafe, on a file this test wrote
    assert marker.read_text() == "ran"


def test_other_classes_are_refused(tmp_path: Path) -> None:
    path = write_pickle(tmp_path / "cls.pkl", gmr_dict(link_body_list=Path("x")))
    with pytest.raises(MocapFormatError, match=r"refusing to load pathlib\.\w*Path from cls\.pkl"):
        load_robot_motion(path, joint_names=["a", "b"])


def test_pickle_with_an_unexpected_key_is_refused(tmp_path: Path) -> None:
    path = write_pickle(tmp_path / "key.pkl", gmr_dict(payload=1))
    message = (
        "key.pkl: unexpected key 'payload'; expected keys ['fps', 'root_pos', 'root_rot', 'dof_pos', "
        "'local_body_pos', 'link_body_list']"
    )
    with pytest.raises(MocapFormatError, match=f"^{re.escape(message)}$"):
        load_robot_motion(path, joint_names=["a", "b"])


@pytest.mark.parametrize(("shape", "found"), [((2, 2), "(2, 2)"), ((3,), "(3,)"), ((3, 2, 1), "(3, 2, 1)")])
def test_pickle_with_a_wrong_dof_pos_shape_is_refused(tmp_path: Path, shape: tuple, found: str) -> None:
    path = write_pickle(tmp_path / "shape.pkl", gmr_dict(dof_pos=np.zeros(shape)))
    message = f"shape.pkl: 'dof_pos' has shape {found}, expected (3, n_joints) (T, n_joints)"
    with pytest.raises(MocapFormatError, match=f"^{re.escape(message)}$"):
        load_robot_motion(path, joint_names=["a", "b"])


def test_pickle_with_bad_fps_is_refused(tmp_path: Path) -> None:
    path = write_pickle(tmp_path / "fps.pkl", gmr_dict(fps=0))
    with pytest.raises(
        MocapFormatError, match=r"fps\.pkl: 'fps' must be a finite number > 0 \(frames per second\)"
    ):
        load_robot_motion(path, joint_names=["a", "b"])


def test_nan_in_a_csv_row_is_refused_with_its_line(tmp_path: Path) -> None:
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.npz"))
    save_robot_motion(motion, tmp_path / "m.csv")
    lines = (tmp_path / "m.csv").read_text().splitlines()
    values = lines[4].split(",")  # line 5: frame 3
    values[7] = "nan"
    lines[4] = ",".join(values)
    (tmp_path / "m.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(MocapFormatError, match=r"^m\.csv: line 5: value 8 is 'nan' \(non-finite"):
        load_robot_motion(tmp_path / "m.csv")


def test_a_csv_row_with_a_missing_value_is_refused_with_its_line(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("# fps=30; joints=a,b\n0,0,0,0,0,0,1,0.1,0.2\n0,0,0,0,0,0,1,0.1\n")
    with pytest.raises(MocapFormatError, match=r"^m\.csv: line 3: got 8 values, expected 9"):
        load_robot_motion(tmp_path / "m.csv")


@pytest.mark.parametrize("name", ["motion.bvh", "motion.json", "motion"])
def test_an_unknown_suffix_is_refused_listing_the_valid_ones(tmp_path: Path, name: str) -> None:
    valid = r"valid suffixes: \.pkl, \.pickle \(GMR pickle\), \.npz \(pickle-free arrays\), \.csv"
    (tmp_path / name).write_text("x")
    with pytest.raises(MocapFormatError, match=rf"^{re.escape(name)}: cannot read a robot motion .*{valid}"):
        load_robot_motion(tmp_path / name)
    motion = load_robot_motion(shared("walk1_subject1_unitree_g1.npz"))
    with pytest.raises(MocapFormatError, match=rf"cannot write a robot motion .*{valid}"):
        save_robot_motion(motion, tmp_path / name)


def _motion(**change: object) -> RobotMotion:
    fields: dict[str, object] = {
        "times": np.arange(4) / 10.0,
        "p_world_root": np.zeros((4, 3)),
        "quat_world_root_xyzw": np.tile([0.0, 0.0, 0.0, 1.0], (4, 1)),
        "joint_names": ("a", "b"),
        "joint_angles": np.zeros((4, 2)),
        "source": "mem",
    }
    fields.update(change)
    return RobotMotion(**fields)  # type: ignore[arg-type]


def test_motion_checks_its_arrays() -> None:
    root = np.zeros((4, 3))
    root[2, 1] = np.nan
    with pytest.raises(MocapFormatError, match=r"^mem: frame 2: non-finite value in p_world_root"):
        _motion(p_world_root=root)
    with pytest.raises(MocapFormatError, match=r"^mem: frame 2: times must be strictly increasing"):
        _motion(times=np.array([0.0, 0.1, 0.1, 0.2]))
    with pytest.raises(MocapFormatError, match=r"joint_angles has shape \(4, 3\), expected \(4, 2\)"):
        _motion(joint_angles=np.zeros((4, 3)))
    with pytest.raises(MocapFormatError, match=r"^mem: duplicate joint names \['a'\]"):
        _motion(joint_names=("a", "a"))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    quat[3] = [0.0, 0.0, 0.0, 0.1]
    with pytest.raises(
        MocapFormatError, match=r"^mem: frame 3: root quaternion .* norm 0\.1, outside \[0\.5, 1\.5\]"
    ):
        _motion(quat_world_root_xyzw=quat)


def test_motion_normalises_quaternions_and_gives_fps() -> None:
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (4, 1))
    quat[1] = [0.0, 0.0, 0.6, 1.2]
    motion = _motion(quat_world_root_xyzw=quat)
    np.testing.assert_allclose(np.linalg.norm(motion.quat_world_root_xyzw, axis=1), 1.0, rtol=0, atol=1e-15)
    assert np.array_equal(motion.quat_world_root_xyzw[0], [0.0, 0.0, 0.0, 1.0])
    assert motion.fps == pytest.approx(10.0)
    assert _motion(times=np.array([0.0, 0.1, 0.3, 0.4])).fps is None
