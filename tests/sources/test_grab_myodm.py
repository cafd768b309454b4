"""Tests of the grab-myodm source (MyoDM GRAB motions replayed through the MyoHand).

The first test fetches the myosuite 2.12.2 wheel into the cache if it is not there
(network needed once); later runs are offline.
"""

from __future__ import annotations

import functools
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pydantic
import pytest

from pkda_datagen.demo import Demonstration
from pkda_datagen.errors import SourceError
from pkda_datagen.poses import quat_wxyz_to_mat, world_to_object
from pkda_datagen.sources import SOURCE_KINDS, load_demonstration, myodm_data
from pkda_datagen.sources import grab_myodm as g

LEGACY = {"cylindersmall_lift", "fryingpan_cook2", "hand_pass1", "knife_lift", "wineglass_drink1"}


@functools.lru_cache(maxsize=None)
def demo_of(task: str) -> Demonstration:
    return g.load(g.GrabMyoDMInput(kind="grab-myodm", task=task), entry_id=f"test-{task}")


def lowest_mesh_z(demo: Demonstration, frame: int) -> float:
    mesh = g.load_mesh(demo.object_mesh)
    rot = quat_wxyz_to_mat(demo.object_quat_wxyz[frame])
    return float((mesh.vertices @ rot.T + demo.object_pos_world[frame])[:, 2].min())


# ----------------------------------------------------------------------------- data


def test_data_cache_is_idempotent_and_fast():
    root = myodm_data.ensure_myodm_data()
    import time

    t0 = time.perf_counter()
    assert myodm_data.ensure_myodm_data() == root
    assert time.perf_counter() - t0 < 0.05
    assert (myodm_data.myo_sim_dir(root) / "hand" / "assets" / "myohand_body.xml").is_file()
    assert (myodm_data.object_sim_dir(root) / "mug" / "mug.stl").is_file()


def test_pip_failure_is_a_source_error(tmp_path, monkeypatch):
    monkeypatch.setenv("PKDA_CACHE_DIR", str(tmp_path))

    def failing_run(cmd, **kwargs):
        return subprocess.CompletedProcess(
            cmd, 1, stdout="", stderr="ERROR: network is unreachable"
        )

    monkeypatch.setattr(myodm_data.subprocess, "run", failing_run)
    with pytest.raises(SourceError) as err:
        myodm_data.ensure_myodm_data()
    msg = str(err.value)
    assert "network" in msg and myodm_data.WHEEL_NAME in msg and str(tmp_path / "wheels") in msg


def test_wrong_wheel_hash_is_a_source_error(tmp_path):
    fake = tmp_path / myodm_data.WHEEL_NAME
    with zipfile.ZipFile(fake, "w") as zf:
        zf.writestr("myosuite/envs/myo/myodm/data/x.txt", "x")
    with pytest.raises(SourceError, match="sha256"):
        myodm_data._check_wheel(fake)


def test_extraction_is_atomic_and_filtered(tmp_path):
    wheel = tmp_path / "w.whl"
    with zipfile.ZipFile(wheel, "w") as zf:
        zf.writestr("myosuite/envs/myo/myodm/data/MyoHand_a_b.npz", "data")
        zf.writestr("myosuite/envs/myo/myodm/myodm_v0.py", "code")
    root = tmp_path / "cache" / myodm_data.CACHE_FOLDER
    myodm_data._extract(wheel, root)
    assert (root / "myosuite/envs/myo/myodm/data/MyoHand_a_b.npz").is_file()
    assert not (root / "myosuite/envs/myo/myodm/myodm_v0.py").exists()
    assert (root / myodm_data._COMPLETE_MARKER).is_file()
    assert [p.name for p in root.parent.iterdir()] == [myodm_data.CACHE_FOLDER]  # no temp dir left


# ----------------------------------------------------------------------------- loading


def test_all_95_tasks_load_into_valid_demonstrations():
    tasks = g.available_tasks()
    assert len(tasks) == 95
    assert "mug_drink3" in tasks and "post_process" not in " ".join(tasks)
    for task in tasks:
        demo = demo_of(task)
        T = demo.num_frames
        assert demo.fps == 25.0
        assert demo.source_kind == "grab-myodm" and demo.source_id == task and demo.task == task
        assert demo.object_name == task.split("_")[0]
        assert Path(demo.object_mesh).is_file() and Path(demo.object_mesh).is_absolute()
        hulls = [Path(p) for p in demo.object_collision_meshes]
        assert hulls and all(p.is_file() for p in hulls)
        assert [int(p.stem[7:]) for p in hulls] == list(range(len(hulls)))
        assert "non-commercial" in demo.licence
        assert demo.extra["legacy"] == (task in LEGACY), task
        assert demo.extra["rows_dropped"] == 1 and demo.extra["myodm_file"] == f"MyoHand_{task}.npz"
        assert 0 <= demo.extra["grasp_frame"] < T
        # palm frame: proper rotations
        R = demo.palm_rot_world
        assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-9)
        assert np.allclose(np.linalg.det(R), 1.0, atol=1e-9)
        # no row-0 glitch: the first step is as small as the rest of the motion (<= 0.6 mm measured)
        assert np.linalg.norm(demo.object_pos_world[1] - demo.object_pos_world[0]) < 0.002, task
        # fingertips form a hand: every tip 4..25 cm from the wrist
        reach = np.linalg.norm(demo.fingertips_world - demo.wrist_pos_world[:, None], axis=-1)
        assert reach.min() > 0.03 and reach.max() < 0.25, task
        assert 1 <= len(demo.contact_fingers) <= 5


@pytest.mark.parametrize("task", ["mug_drink3", "cup_pour1", "cylindersmall_lift"])
def test_rest_pose_lies_on_the_table(task):
    assert abs(lowest_mesh_z(demo_of(task), 0)) < 0.005


def test_wineglass_scene_is_raised_out_of_the_table():
    """The wineglass files sit 57 mm inside the table; rest_on_table lifts object and hand together."""
    raised = demo_of("wineglass_drink1")
    sunk = g.load(
        g.GrabMyoDMInput(kind="grab-myodm", task="wineglass_drink1", rest_on_table=False), "sunk"
    )
    assert lowest_mesh_z(sunk, 0) == pytest.approx(-0.057, abs=0.003)
    assert lowest_mesh_z(raised, 0) == pytest.approx(0.0, abs=1e-6)
    lift = raised.extra["table_lift_m"]
    assert lift == pytest.approx(0.057, abs=0.003) and sunk.extra["table_lift_m"] == 0.0
    offset = np.array([0.0, 0.0, lift])
    assert np.allclose(raised.object_pos_world, sunk.object_pos_world + offset, atol=1e-6)
    assert np.allclose(raised.fingertips_world, sunk.fingertips_world + offset, atol=1e-6)
    assert np.allclose(raised.wrist_pos_world, sunk.wrist_pos_world + offset, atol=1e-6)
    assert np.allclose(raised.contacts_obj, sunk.contacts_obj, atol=1e-9)  # the grasp is unchanged


def test_table_lift_leaves_resting_and_floating_objects():
    mesh = g.load_mesh(demo_of("mug_drink3").object_mesh)
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    low = float(mesh.vertices[:, 2].min())
    assert (
        g.table_lift_m(mesh, np.array([0, 0, -low - 0.004]), identity, 0.005) == 0.0
    )  # 4 mm in: tolerated
    assert (
        g.table_lift_m(mesh, np.array([0, 0, -low + 0.015]), identity, 0.005) == 0.0
    )  # floating: left
    assert g.table_lift_m(mesh, np.array([0, 0, -low - 0.02]), identity, 0.005) == pytest.approx(
        0.02
    )
    assert demo_of("mug_drink3").extra["table_lift_m"] == 0.0


def test_row0_glitch_is_dropped():
    raw = np.load(g._task_files_cached(myodm_data.ensure_myodm_data())["mug_drink3"])
    demo = demo_of("mug_drink3")
    assert demo.num_frames == raw["robot"].shape[0] - 1
    assert np.allclose(demo.object_pos_world[0], raw["object"][1, :3] + [0, 0, 0.035])


def test_fingertips_near_the_object_at_the_grasp_frame():
    demo = demo_of("mug_drink3")
    k = demo.extra["grasp_frame"]
    dist = g.tip_surface_distances(demo, [k])[0]
    assert dist[0] < 0.02  # thumb
    assert np.sum(dist < 0.02) >= 3
    assert 0 in demo.contact_fingers and len(demo.contact_fingers) >= 3
    # contact points lie on the mesh surface, in the object frame
    d_contacts, _ = g.surface_distance(g.load_mesh(demo.object_mesh), demo.contacts_obj)
    assert np.abs(d_contacts).max() < 1e-6
    # and near the tips they belong to
    tips_obj = world_to_object(
        demo.fingertips_world[[k]], demo.object_pos_world[[k]], demo.object_quat_wxyz[[k]]
    )[0]
    assert np.linalg.norm(tips_obj[demo.contact_fingers] - demo.contacts_obj, axis=1).max() < 0.05


def test_palm_normal_points_toward_the_object():
    demo = demo_of("mug_drink3")
    moving = g.moving_mask(demo.object_pos_world, demo.object_quat_wxyz)
    assert moving.sum() > 30
    assert np.median(g.palm_normal_to_object_deg(demo)[moving]) < 60.0


def test_palm_frame_agrees_with_lunate_axes():
    """The lunate body's axes are +x radial, -y distal, -z palmar (GRAB_MYODM.md 3)."""
    demo = demo_of("mug_drink3")
    kin = g.hand_kinematics()
    rec = g.read_myodm_file(g._task_files_cached(myodm_data.ensure_myodm_data())["mug_drink3"])
    lunate = kin.forward(rec.robot_qpos).wrist_rot_world
    R = demo.palm_rot_world
    for col, axis, sign in ((0, 0, 1.0), (1, 1, -1.0), (2, 2, -1.0)):
        cos = np.sum(R[:, :, col] * sign * lunate[:, :, axis], axis=-1)
        assert np.median(cos) > np.cos(np.radians(30.0))


def test_quality_flags_hammer_and_passes_good_tasks():
    bad = g.quality(demo_of("hammer_use1"))
    assert not bad.ok and bad.frac_thumb_plus_one < 0.2
    for task in ("mug_drink3", "cup_pour1", "banana_pass1"):
        q = g.quality(demo_of(task))
        assert q.ok, q.line()
        assert task in q.line() and "ok" in q.line()
    mug = g.quality(demo_of("mug_drink3"))
    assert mug.frac_thumb_plus_one > 0.95 and mug.num_moving == 65
    assert np.allclose(mug.median_dist_cm, [0.6, 0.8, 0.9, 0.0, 0.6], atol=0.15)


# ----------------------------------------------------------------------------- errors, registry, io


def test_unknown_task_names_entry_field_and_close_match():
    with pytest.raises(SourceError) as err:
        g.load(g.GrabMyoDMInput(kind="grab-myodm", task="mug_drink"), entry_id="my-entry")
    msg = str(err.value)
    assert "my-entry" in msg and "'task'" in msg and "mug_drink3" in msg


def test_input_model_forbids_extra_fields():
    with pytest.raises(pydantic.ValidationError):
        g.GrabMyoDMInput(kind="grab-myodm", task="mug_drink3", fps=30)
    with pytest.raises(pydantic.ValidationError):
        g.GrabMyoDMInput(kind="dexycb", task="mug_drink3")


def test_registry_dispatches_and_rejects_unknown_kinds():
    assert {"grab-myodm", "demo"} <= set(SOURCE_KINDS)
    assert SOURCE_KINDS["grab-myodm"].input_model is g.GrabMyoDMInput
    demo = load_demonstration(g.GrabMyoDMInput(kind="grab-myodm", task="cup_pour1"), "e1")
    assert demo.source_id == "cup_pour1"

    class Other(pydantic.BaseModel):
        kind: str = "no-such-kind"  # ("video" is a real kind since issue 5)

    with pytest.raises(SourceError) as err:
        load_demonstration(Other(), "e2")
    assert "e2" in str(err.value) and "grab-myodm" in str(err.value)


def test_npz_round_trip(tmp_path):
    demo = demo_of("mug_drink3")
    back = Demonstration.load(demo.save(tmp_path / "mug.npz"))
    for name in (
        "fingertips_world",
        "wrist_pos_world",
        "palm_rot_world",
        "object_pos_world",
        "object_quat_wxyz",
        "contacts_obj",
        "contact_fingers",
    ):
        # Demonstration.validate renormalises quaternions on every construction: ULP-level changes
        assert np.allclose(getattr(back, name), getattr(demo, name), rtol=0, atol=1e-12), name
    assert back.fps == demo.fps and back.extra == demo.extra
    assert (
        back.object_mesh == demo.object_mesh
        and back.object_collision_meshes == demo.object_collision_meshes
    )
    assert back.licence == demo.licence and back.task == demo.task
    assert np.allclose(g.palm_normal_to_object_deg(back), g.palm_normal_to_object_deg(demo))
