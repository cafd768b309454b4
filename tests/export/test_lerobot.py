"""LeRobotEpisodeWriter: write with LeRobot's own API, reload with LeRobotDataset."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"  # before lerobot / huggingface_hub are imported

import json
from pathlib import Path

import numpy as np
import pytest

from pkda_datagen.errors import ExportError
from pkda_datagen.export.features import ENV_STATE_NAMES
from pkda_datagen.export.gate import should_export
from pkda_datagen.export.lerobot import LeRobotEpisodeWriter

from . import ACTUATORS, HAND_JOINTS, make_episode, make_verdict

lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")
LeRobotDataset = lerobot_dataset.LeRobotDataset

REPO = "pkda/export_test"
FPS = 20
CAM = "front"
SHAPE = (32, 32, 3)
LICENCE = "CC-BY-NC-4.0"


def _writer(root: Path, cameras=(CAM,), **kw) -> LeRobotEpisodeWriter:
    return LeRobotEpisodeWriter(
        root=root,
        repo_id=REPO,
        fps=FPS,
        robot_type="test_hand",
        joint_names=HAND_JOINTS,
        actuator_names=ACTUATORS,
        camera_names=list(cameras),
        image_shape=SHAPE if cameras else None,
        licence=LICENCE,
        **kw,
    )


def _column(ds, key: str) -> np.ndarray:
    return np.stack([np.asarray(v) for v in ds.hf_dataset[key]])


@pytest.fixture(scope="module")
def two_episode_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds") / "dataset"
    # episode 0 stores its joints in another order: the writer must map by name
    ep0 = make_episode(num_steps=30, fps=FPS, seed=0, joint_order=list(reversed(HAND_JOINTS)))
    ep1 = make_episode(num_steps=25, fps=FPS, seed=1)
    v0 = make_verdict(tsr_success=True, dtw=0.125)
    v1 = make_verdict(tsr_success=False, dtw=0.5)
    with _writer(root) as w:
        assert w.add_episode(ep0, v0, task="pick the wedge", entry_id="e0", success=True) == 0
        assert w.add_episode(ep1, v1, task="lift the wedge", entry_id="e1", success=False) == 1
    assert w.finalized
    return root, (ep0, ep1), (v0, v1)


def test_reload_counts_and_features(two_episode_dataset):
    root, (ep0, ep1), _ = two_episode_dataset
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 2
    assert ds.num_frames == ep0.num_steps + ep1.num_steps
    feats = ds.meta.features
    assert feats["observation.state"]["names"] == HAND_JOINTS
    assert tuple(feats["observation.state"]["shape"]) == (len(HAND_JOINTS),)
    assert feats["action"]["names"] == ACTUATORS
    assert feats["observation.environment_state"]["names"] == list(ENV_STATE_NAMES)
    assert feats[f"observation.images.{CAM}"]["dtype"] == "video"
    assert feats["tsr_success"]["dtype"] == "bool"
    assert feats["dtw_distance"]["dtype"] == "float32"
    assert feats["pkda_success"]["dtype"] == "bool"
    assert ds.meta.robot_type == "test_hand"
    assert ds.fps == FPS
    tasks = set(ds.meta.tasks.index)
    assert tasks == {"pick the wedge", "lift the wedge"}


def test_values_round_trip(two_episode_dataset):
    root, (ep0, ep1), (v0, v1) = two_episode_dataset
    ds = LeRobotDataset(REPO, root=root)
    state = _column(ds, "observation.state")
    action = _column(ds, "action")
    env = _column(ds, "observation.environment_state")
    episode_index = _column(ds, "episode_index").reshape(-1)

    def by_name(ep, arr, names, want):
        return arr[:, [names.index(n) for n in want]]

    want_state = np.vstack([by_name(ep0, ep0.qpos, ep0.joint_names, HAND_JOINTS), ep1.qpos])
    want_action = np.vstack([by_name(ep0, ep0.ctrl, ep0.actuator_names, ACTUATORS), ep1.ctrl])
    want_env = np.vstack([np.hstack([e.object_pos_world, e.object_quat_wxyz]) for e in (ep0, ep1)])
    np.testing.assert_allclose(state, want_state.astype(np.float32), rtol=0, atol=1e-7)
    np.testing.assert_allclose(action, want_action.astype(np.float32), rtol=0, atol=1e-7)
    np.testing.assert_allclose(env, want_env.astype(np.float32), rtol=0, atol=1e-7)
    np.testing.assert_array_equal(episode_index, [0] * ep0.num_steps + [1] * ep1.num_steps)

    tsr = _column(ds, "tsr_success").reshape(-1)
    dtw = _column(ds, "dtw_distance").reshape(-1)
    ok = _column(ds, "pkda_success").reshape(-1)
    n0 = ep0.num_steps
    assert tsr.dtype == bool and tsr[:n0].all() and not tsr[n0:].any()
    assert ok[:n0].all() and not ok[n0:].any()
    np.testing.assert_allclose(dtw[:n0], v0.dtw_distance)
    np.testing.assert_allclose(dtw[n0:], v1.dtw_distance)
    ts = _column(ds, "timestamp").reshape(-1)
    np.testing.assert_allclose(ts[:n0], np.arange(n0) / FPS, atol=1e-6)


def test_video_frame_decodes(two_episode_dataset):
    root, (ep0, ep1), _ = two_episode_dataset
    ds = LeRobotDataset(REPO, root=root)
    key = f"observation.images.{CAM}"
    for idx, (ep, t) in ((3, (ep0, 3)), (ep0.num_steps + 7, (ep1, 7))):
        item = ds[idx]
        img = item[key]
        assert tuple(img.shape) == (3, SHAPE[0], SHAPE[1])
        got = img.numpy().transpose(1, 2, 0) * 255.0
        want = ep.images[CAM][t].astype(np.float64)
        # lossy codec: compare per-channel means
        np.testing.assert_allclose(got.mean(axis=(0, 1)), want.mean(axis=(0, 1)), atol=12)
        assert item["task"] in ("pick the wedge", "lift the wedge")
        assert bool(item["tsr_success"]) == (idx < ep0.num_steps)


def test_licence_and_sidecar(two_episode_dataset):
    root, (ep0, ep1), (v0, v1) = two_episode_dataset
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["license"] == LICENCE
    assert info["pkda"]["licence"] == LICENCE
    assert info["total_episodes"] == 2
    lines = (root / "meta" / "pkda_episodes.jsonl").read_text().splitlines()
    records = [json.loads(line) for line in lines]
    assert [r["entry_id"] for r in records] == ["e0", "e1"]
    assert [r["episode_index"] for r in records] == [0, 1]
    assert [r["success"] for r in records] == [True, False]
    assert all(r["licence"] == LICENCE for r in records)
    assert records[0]["verdict"]["dtw_distance"] == v0.dtw_distance
    assert records[1]["verdict"]["failure_reasons"] == v1.failure_reasons
    assert records[0]["verdict"]["fingertip_error_mm"] is None  # NaN -> null, strict JSON
    assert not (root / "images").exists()  # temporary frame PNGs cleaned up


def test_exception_inside_with_leaves_loadable_dataset(tmp_path):
    root = tmp_path / "crash"
    with pytest.raises(RuntimeError, match="boom"):
        with _writer(root) as w:
            w.add_episode(make_episode(num_steps=12, fps=FPS), make_verdict(), "t", "e0", True)
            raise RuntimeError("boom")
    assert w.finalized
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 1 and ds.num_frames == 12
    assert tuple(ds[11][f"observation.images.{CAM}"].shape) == (3, 32, 32)


def test_bad_episode_is_rejected_and_earlier_ones_kept(tmp_path):
    root = tmp_path / "bad"
    with _writer(root) as w:
        w.add_episode(make_episode(num_steps=10, fps=FPS), make_verdict(), "t", "e0", True)
        with pytest.raises(ExportError, match="camera 'front'"):
            w.add_episode(
                make_episode(num_steps=10, fps=FPS, image_shape=None),
                make_verdict(),
                "t",
                "e1",
                True,
            )
        with pytest.raises(ExportError, match="control rate"):
            w.add_episode(make_episode(num_steps=10, fps=FPS * 2), make_verdict(), "t", "e2", True)
        bad = make_episode(num_steps=10, fps=FPS)
        bad.joint_names = ["nope"] + bad.joint_names[1:]
        with pytest.raises(ExportError, match="nope|wrist_x"):
            w.add_episode(bad, make_verdict(), "t", "e3", True)
        w.add_episode(make_episode(num_steps=8, fps=FPS, seed=2), make_verdict(), "t", "e4", True)
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 18
    lines = (root / "meta" / "pkda_episodes.jsonl").read_text().splitlines()
    assert [json.loads(x)["entry_id"] for x in lines] == ["e0", "e4"]


def test_no_camera_dataset_and_idempotent_finalize(tmp_path):
    root = tmp_path / "nocam"
    w = _writer(root, cameras=())
    assert not any(k.startswith("observation.images.") for k in w.features())
    w.add_episode(
        make_episode(num_steps=6, fps=FPS, image_shape=None), make_verdict(), "t", "e0", True
    )
    w.finalize()
    w.finalize()
    with pytest.raises(ExportError, match="finalized"):
        w.add_episode(
            make_episode(num_steps=6, fps=FPS, image_shape=None), make_verdict(), "t", "e1", True
        )
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 1 and ds.num_frames == 6


def test_existing_root(tmp_path):
    root = tmp_path / "used"
    root.mkdir()
    (root / "something").write_text("x")
    with pytest.raises(ExportError, match="not empty"):
        _writer(root)
    empty = tmp_path / "empty"
    empty.mkdir()
    w = _writer(empty, cameras=())
    w.finalize()
    assert (empty / "meta" / "info.json").is_file()


def test_should_export():
    ok, bad = make_verdict(tsr_success=True), make_verdict(tsr_success=False)
    assert should_export(ok, "successes") and not should_export(bad, "successes")
    assert should_export(ok, "all") and should_export(bad, "all")
    pushed = make_verdict(tsr_success=True)
    pushed.sr_grasp = False  # intentions match but the object was only pushed along
    assert not should_export(pushed, "successes") and should_export(pushed, "all")
    thrown = make_verdict(tsr_success=True)
    thrown.sr_follow = False  # grasped and TSR passes, but the object was dropped after the grasp
    assert not thrown.success and thrown.grasped_tsr
    assert not should_export(thrown, "successes") and not should_export(thrown, "followed")
    assert should_export(thrown, "grasped_tsr") and should_export(thrown, "all")
    assert should_export(ok, "followed") and not should_export(bad, "followed")
    assert not should_export(pushed, "grasped_tsr")
    diverged = make_verdict(tsr_success=True)
    diverged.diverged = True  # never exported, whatever keep says
    assert not any(
        should_export(diverged, keep) for keep in ("successes", "grasped_tsr", "all", "followed")
    )
    with pytest.raises(ExportError, match="keep"):
        should_export(ok, "some")


def test_failure_while_adding_frames_discards_only_that_episode(tmp_path, monkeypatch):
    root = tmp_path / "midway"
    with _writer(root) as w:
        w.add_episode(make_episode(num_steps=10, fps=FPS), make_verdict(), "t", "e0", True)
        real_add = w.dataset.add_frame
        calls = {"n": 0}

        def flaky(frame):
            calls["n"] += 1
            if calls["n"] == 6:
                raise OSError("disk full")
            real_add(frame)

        monkeypatch.setattr(w.dataset, "add_frame", flaky)
        with pytest.raises(ExportError, match="disk full"):
            w.add_episode(
                make_episode(num_steps=10, fps=FPS, seed=1), make_verdict(), "t", "e1", True
            )
        assert not (root / "images" / f"observation.images.{CAM}" / "episode-000001").exists()
        monkeypatch.setattr(w.dataset, "add_frame", real_add)
        w.add_episode(make_episode(num_steps=7, fps=FPS, seed=2), make_verdict(), "t", "e2", True)
    ds = LeRobotDataset(REPO, root=root)
    assert ds.num_episodes == 2 and ds.num_frames == 17
    np.testing.assert_array_equal(
        _column(ds, "frame_index").reshape(-1), list(range(10)) + list(range(7))
    )
    assert tuple(ds[16][f"observation.images.{CAM}"].shape) == (3, 32, 32)


def test_contact_rich_features_round_trip_by_name(tmp_path):
    from pkda_datagen.export.features import (
        EE_KEY,
        HUMAN_TIPS_KEY,
        OBJECT_VEL_KEY,
        TIP_CONTACT_KEY,
        TIP_FORCE_KEY,
        TIPS_KEY,
    )
    from pkda_datagen.poses import pose_velocity_world

    from . import FINGERS

    root = tmp_path / "rich"
    ep = make_episode(num_steps=12, fps=FPS, image_shape=None)
    ep.fingertip_contact[4:8, 1] = True
    declared = list(reversed(FINGERS))  # the dataset's order differs from the episode's
    with _writer(root, cameras=(), finger_names=declared) as w:
        w.add_episode(ep, make_verdict(), "t", "e0", True)
    ds = LeRobotDataset(REPO, root=root)
    feats = ds.meta.features
    assert feats[TIP_CONTACT_KEY]["names"] == declared and feats[TIPS_KEY]["names"][:3] == [
        f"{declared[0]}.x",
        f"{declared[0]}.y",
        f"{declared[0]}.z",
    ]
    order = [FINGERS.index(f) for f in declared]
    np.testing.assert_allclose(
        _column(ds, EE_KEY), np.c_[ep.wrist_pos_world, ep.wrist_quat_wxyz], atol=1e-6
    )
    np.testing.assert_allclose(
        _column(ds, TIPS_KEY), ep.fingertips_world[:, order].reshape(12, -1), atol=1e-6
    )
    np.testing.assert_allclose(
        _column(ds, HUMAN_TIPS_KEY), ep.human_fingertips_world[:, order].reshape(12, -1), atol=1e-6
    )
    np.testing.assert_array_equal(
        _column(ds, TIP_CONTACT_KEY), ep.fingertip_contact[:, order].astype(np.float32)
    )
    np.testing.assert_allclose(
        _column(ds, TIP_FORCE_KEY), ep.fingertip_force_n[:, order], rtol=1e-6
    )
    np.testing.assert_allclose(
        _column(ds, OBJECT_VEL_KEY),
        pose_velocity_world(ep.time_s, ep.object_pos_world, ep.object_quat_wxyz),
        atol=1e-5,
    )


def test_pose_velocity_of_a_known_motion():
    from scipy.spatial.transform import Rotation

    from pkda_datagen.poses import pose_velocity_world

    t = np.arange(20) * 0.02
    w = np.array([0.3, -1.0, 2.0])
    quat = Rotation.from_rotvec(t[:, None] * w).as_quat()[:, [3, 0, 1, 2]]
    pos = np.c_[0.5 * t, -t, np.zeros_like(t)]
    v = pose_velocity_world(t, pos, quat)
    np.testing.assert_allclose(v, np.tile([0.5, -1.0, 0.0, *w], (20, 1)), atol=1e-9)


def test_an_abandoned_dataset_stays_deleted_after_garbage_collection(tmp_path):
    # LeRobot flushes buffered episode metadata when a dataset object is collected; an abandoned
    # writer closes it first, or the deleted root came back later as a stray ".partial" folder.
    import gc

    root = tmp_path / "abandoned"
    w = _writer(root)
    w.add_episode(make_episode(num_steps=6, fps=FPS), make_verdict(), "t", "e0", True)
    w.abandon()
    assert not root.exists()
    del w
    gc.collect()
    assert not root.exists()


def test_the_episode_time_is_the_environment_states_last_value_when_asked(tmp_path):
    root = tmp_path / "timed"
    w = _writer(root, cameras=(), time_in_environment_state=True)
    assert w.features()["observation.environment_state"]["names"] == [*ENV_STATE_NAMES, "time_s"]
    ep = make_episode(num_steps=6, fps=FPS, image_shape=None)
    w.add_episode(ep, make_verdict(), "t", "e0", True)
    w.finalize()
    env = _column(LeRobotDataset(REPO, root=root), "observation.environment_state")
    assert env.shape == (6, 8)
    np.testing.assert_allclose(env[:, 7], np.arange(6) / FPS, atol=1e-6)
    np.testing.assert_allclose(env[:, :3], ep.object_pos_world, atol=1e-6)
    np.testing.assert_allclose(env[:, 3:7], ep.object_quat_wxyz, atol=1e-6)
