import numpy as np
import pytest

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import DemonstrationError


def make_demo(T: int = 6) -> Demonstration:
    rng = np.random.default_rng(0)
    return Demonstration(
        fps=25.0,
        fingertips_world=rng.normal(size=(T, 5, 3)),
        wrist_pos_world=rng.normal(size=(T, 3)),
        palm_rot_world=np.tile(np.eye(3), (T, 1, 1)),
        object_pos_world=rng.normal(size=(T, 3)),
        object_quat_wxyz=np.tile([1.0, 0, 0, 0], (T, 1)),
        object_mesh="/tmp/x.stl",
        contacts_obj=rng.normal(size=(2, 3)),
        contact_fingers=np.array([0, 1]),
        source_kind="test",
        source_id="t",
        licence="CC0",
        task="t_task",
        extra={"a": 1},
    )


def test_round_trip(tmp_path):
    demo = make_demo()
    back = Demonstration.load(demo.save(tmp_path / "d.npz"))
    for name in (
        "fingertips_world",
        "wrist_pos_world",
        "palm_rot_world",
        "object_pos_world",
        "object_quat_wxyz",
        "contacts_obj",
        "contact_fingers",
    ):
        np.testing.assert_array_equal(getattr(back, name), getattr(demo, name))
    assert (
        back.fps == 25.0
        and back.licence == "CC0"
        and back.extra == {"a": 1}
        and back.task == "t_task"
    )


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
    monkeypatch.chdir(tmp_path)  # the working directory is not the npz's folder
    loaded = Demonstration.load("capture/d.npz")
    assert loaded.object_mesh == str(folder.resolve() / "mug.obj")
    assert loaded.object_collision_meshes == [str(folder.resolve() / "hulls" / "h0.stl")]


def test_time_scaled_plays_the_same_frames_slower():
    from tests.fuzz.targets import base_demo

    demo = base_demo()
    slow = demo.time_scaled(1.5)
    assert slow.fps == pytest.approx(demo.fps / 1.5) and slow.duration_s == pytest.approx(
        1.5 * demo.duration_s
    )
    np.testing.assert_array_equal(slow.object_pos_world, demo.object_pos_world)
    assert slow.extra["time_scale"] == 1.5 and "time_scale" not in demo.extra


def test_moved_rigidly_keeps_every_hand_object_relation():
    import dataclasses

    from scipy.spatial.transform import Rotation

    from pkda_datagen.poses import RigidMotion, world_to_object

    demo = dataclasses.replace(
        make_demo(8),
        object_quat_wxyz=Rotation.random(8, random_state=3).as_quat()[:, [3, 0, 1, 2]],
        palm_rot_world=Rotation.random(8, random_state=4).as_matrix(),
    )
    motion = RigidMotion.on_table(0.7, demo.object_pos_world[0], [0.05, -0.02])
    moved = demo.moved_rigidly(motion)
    # Contacts are in the object frame: unchanged; so are the fingertips and the wrist seen from the object.
    np.testing.assert_array_equal(moved.contacts_obj, demo.contacts_obj)
    np.testing.assert_array_equal(moved.contact_fingers, demo.contact_fingers)
    for field_name in ("fingertips_world", "wrist_pos_world"):
        before = getattr(demo, field_name).reshape(demo.num_frames, -1, 3)
        after = getattr(moved, field_name).reshape(demo.num_frames, -1, 3)
        np.testing.assert_allclose(
            world_to_object(after, moved.object_pos_world, moved.object_quat_wxyz),
            world_to_object(before, demo.object_pos_world, demo.object_quat_wxyz),
            atol=1e-12,
        )
    # The palm frame turned with the object: its axes in the object frame are unchanged.
    from pkda_datagen.poses import quat_wxyz_to_mat

    rel = lambda d: np.einsum(
        "tji,tjk->tik", quat_wxyz_to_mat(d.object_quat_wxyz), d.palm_rot_world
    )  # noqa: E731
    np.testing.assert_allclose(rel(moved), rel(demo), atol=1e-12)
    # The object starts where the motion puts it, and moving back restores the demonstration.
    np.testing.assert_allclose(
        moved.object_pos_world[0], demo.object_pos_world[0] + [0.05, -0.02, 0.0], atol=1e-12
    )
    back = moved.moved_rigidly(motion.inverse())
    for name in ("fingertips_world", "wrist_pos_world", "palm_rot_world", "object_pos_world"):
        np.testing.assert_allclose(getattr(back, name), getattr(demo, name), atol=1e-12)
    same_rotation = np.abs(
        np.sum(back.object_quat_wxyz * demo.object_quat_wxyz, axis=1)
    )  # q and -q are one rotation
    np.testing.assert_allclose(same_rotation, 1.0, atol=1e-12)
    assert moved.extra["moved_by"]["trans_world_m"] == motion.trans_world_m.round(12).tolist()
    assert (
        Demonstration.load_bytes(_saved_bytes(moved)).extra["moved_by"] == moved.extra["moved_by"]
    )


def test_zero_motion_is_the_identity():
    from pkda_datagen.poses import RigidMotion

    demo = make_demo(5)
    same = demo.moved_rigidly(RigidMotion.identity())
    for name in (
        "fingertips_world",
        "wrist_pos_world",
        "palm_rot_world",
        "object_pos_world",
        "object_quat_wxyz",
    ):
        np.testing.assert_allclose(getattr(same, name), getattr(demo, name), atol=1e-15)


def _saved_bytes(demo: Demonstration) -> bytes:
    import io

    buf = io.BytesIO()
    demo.save(buf)
    return buf.getvalue()
