import numpy as np
import pytest

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError


def make_demo(T: int = 6) -> Demonstration:
    rng = np.random.default_rng(0)
    return Demonstration(
        fps=25.0, fingertips_world=rng.normal(size=(T, 5, 3)), wrist_pos_world=rng.normal(size=(T, 3)),
        palm_rot_world=np.tile(np.eye(3), (T, 1, 1)), object_pos_world=rng.normal(size=(T, 3)),
        object_quat_wxyz=np.tile([1.0, 0, 0, 0], (T, 1)), object_mesh="/tmp/x.stl",
        contacts_obj=rng.normal(size=(2, 3)), contact_fingers=np.array([0, 1]),
        source_kind="test", source_id="t", licence="CC0", task="t_task", extra={"a": 1},
    )


def test_round_trip(tmp_path):
    demo = make_demo()
    back = Demonstration.load(demo.save(tmp_path / "d.npz"))
    for name in ("fingertips_world", "wrist_pos_world", "palm_rot_world", "object_pos_world",
                 "object_quat_wxyz", "contacts_obj", "contact_fingers"):
        np.testing.assert_array_equal(getattr(back, name), getattr(demo, name))
    assert back.fps == 25.0 and back.licence == "CC0" and back.extra == {"a": 1} and back.task == "t_task"


def test_wrong_shape_names_field():
    demo = make_demo()
    with pytest.raises(DemonstrationError, match="fingertips_world.*shape"):
        Demonstration(**{**demo.__dict__, "fingertips_world": np.zeros((6, 4, 3))})


def test_non_unit_quaternion_and_nan_are_rejected():
    demo = make_demo()
    with pytest.raises(DemonstrationError, match="object_quat_wxyz"):
        Demonstration(**{**demo.__dict__, "object_quat_wxyz": np.tile([2.0, 0, 0, 0], (6, 1))})
    bad = demo.wrist_pos_world.copy()
    bad[2, 1] = np.nan
    with pytest.raises(DemonstrationError, match="wrist_pos_world.*non-finite"):
        Demonstration(**{**demo.__dict__, "wrist_pos_world": bad})


def test_frame_count_mismatch():
    demo = make_demo()
    with pytest.raises(DemonstrationError, match="object_pos_world"):
        Demonstration(**{**demo.__dict__, "object_pos_world": np.zeros((5, 3))})


def test_truncated_file_is_a_clear_error(tmp_path):
    path = make_demo().save(tmp_path / "d.npz")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DemonstrationError, match="truncated or not an .npz"):
        Demonstration.load(path)


def test_missing_field(tmp_path):
    path = tmp_path / "partial.npz"
    np.savez(path, fps=25.0)
    with pytest.raises(DemonstrationError, match="lacks field"):
        Demonstration.load(path)


def test_cropped():
    demo = make_demo(10).cropped(4)
    assert demo.num_frames == 4 and demo.contacts_obj.shape == (2, 3)


def test_relative_mesh_paths_resolve_against_the_npz_folder(tmp_path, monkeypatch):
    from tests.fuzz.targets import base_demo

    demo = base_demo()
    demo.object_mesh = "mug.obj"
    demo.object_collision_meshes = ["hulls/h0.stl"]
    folder = tmp_path / "capture"
    folder.mkdir()
    demo.save(folder / "d.npz")
    monkeypatch.chdir(tmp_path)            # the working directory is not the npz's folder
    loaded = Demonstration.load("capture/d.npz")
    assert loaded.object_mesh == str(folder.resolve() / "mug.obj")
    assert loaded.object_collision_meshes == [str(folder.resolve() / "hulls" / "h0.stl")]


def test_time_scaled_plays_the_same_frames_slower():
    from tests.fuzz.targets import base_demo

    demo = base_demo()
    slow = demo.time_scaled(1.5)
    assert slow.fps == pytest.approx(demo.fps / 1.5) and slow.duration_s == pytest.approx(1.5 * demo.duration_s)
    np.testing.assert_array_equal(slow.object_pos_world, demo.object_pos_world)
    assert slow.extra["time_scale"] == 1.5 and "time_scale" not in demo.extra
