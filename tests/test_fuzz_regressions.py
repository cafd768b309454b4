"""Each failure the fuzzer found (tests/fuzz/targets.py, tools/fuzz.py), kept as a regression test."""

from __future__ import annotations

import numpy as np
import pytest

from pkda_datagen.errors import (
    DemonstrationError,
    HandError,
    ManifestError,
    SourceError,
)
from pkda_datagen.hands import load_hand
from pkda_datagen.manifest import load_manifest
from tests.fuzz.targets import check_grab, demo_bytes, grab_sequence, hand_doc


def test_garbled_zip_version_field_is_a_demonstration_error():
    # was NotImplementedError("zip file version 10.9") from zipfile
    data = demo_bytes(
        ([("array", "fps", ("truncate", 0, 0.0))], [("flip", 0.9223117339188984, 64)])
    )
    with pytest.raises(DemonstrationError, match="truncated or not an .npz"):
        from pkda_datagen.demo import Demonstration

        Demonstration.load_bytes(data, "x.npz")


@pytest.mark.parametrize(
    "field, value",
    [
        ("object_mesh", 3),
        ("extra", [1, 2]),
        ("task", None),
        ("object_collision_meshes", "hull.stl"),
    ],
)
def test_demonstration_meta_of_the_wrong_type_is_rejected(field, value):
    from pkda_datagen.demo import Demonstration

    data = demo_bytes(([("meta_field", field, value)], []))
    with pytest.raises(DemonstrationError, match=f"field '{field}'"):
        Demonstration.load_bytes(data, "x.npz")


def test_manifest_that_is_not_utf8(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_bytes(b"\x80")
    with pytest.raises(ManifestError, match="not UTF-8"):
        load_manifest(path)


def test_manifest_output_that_is_not_a_path(tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text("entries:\n-\noutput: 1\n")
    with pytest.raises(ManifestError, match="'output' must be a folder path"):
        load_manifest(path)


def test_hand_with_a_repeated_mount_joint_name(tmp_path):
    # was ValueError("repeated name ... in joint") from MuJoCo's spec
    import yaml

    doc = hand_doc("adroit")
    doc.setdefault("mount", {})["joint_names"] = ["a", "a", "b", "c", "d", "e"]
    path = tmp_path / "h.yaml"
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(HandError, match="six different names"):
        load_hand(str(path))


def test_hand_with_a_negative_finger_gain(tmp_path):
    # was accepted, and the critically damped servo's damping became NaN (sqrt of a negative number)
    path = tmp_path / "h.yaml"
    import yaml

    doc = hand_doc("adroit")
    doc.setdefault("finger_actuation", {})["kp"] = -20.0
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(HandError, match="finger_actuation.kp"):
        load_hand(str(path))


@pytest.mark.parametrize(
    "leaf, value",
    [
        ("framerate", ""),
        ("framerate", None),
        ("rhand.params.global_orient", {"a": 1}),
        ("object.params.transl", "text"),
    ],
)
def test_grab_fields_of_the_wrong_type_are_source_errors(leaf, value):
    # were ValueError / TypeError from float() and np.asarray deep in the reader
    assert (
        check_grab(grab_sequence([("replace", leaf, 0, value)])) == "error"
    )  # a project error naming the entry


def test_grab_nan_in_a_pose_is_named():
    data = grab_sequence([("nonfinite", "rhand.params.transl", 3, None)])
    from pkda_datagen.sources import grab, load_demonstration
    from tests.fuzz.targets import _grab_fixture

    fx = _grab_fixture()
    path = fx["path"].parent / "nan_case.npz"
    np.savez(
        path,
        **{
            k: v if isinstance(v, np.ndarray) else np.array(v, dtype=object)
            for k, v in data.items()
        },
    )
    try:
        with pytest.raises(SourceError, match=r"'e'.*rhand.params.transl holds NaN"):
            load_demonstration(
                grab.GrabInput(kind="grab", path=path, mano_model=fx["mano"], fps=None), "e"
            )
    finally:
        path.unlink()


@pytest.mark.parametrize(
    "mutation",
    [
        ("meta", "num_frames", "replace", None),  # was TypeError from int(None)
        ("meta", "num_frames", "replace", -3),  # was ValueError: negative dimensions
        ("meta", "serials", "replace", None),  # was TypeError: 'NoneType' object is not iterable
        ("meta", "mano_sides", "replace", None),  # was TypeError from list(None)
        ("meta", "ycb_ids", "replace", ["", ":"]),  # was ValueError from int('')
        ("meta", "extrinsics", "replace", "x" * 300),  # was OSError: File name too long
    ],
)
def test_dexycb_meta_of_the_wrong_type_is_a_source_error(mutation):
    from tests.fuzz.targets import check_dexycb

    assert check_dexycb([mutation]) == "error"  # a project error naming the entry


# ----------------------------------------------------------------------------- TACO, HOLD, video (tests/fuzz/tree_targets.py)
def test_taco_cut_object_pose_file_is_a_source_error(tmp_path):
    # was EOFError from np.load
    from pkda_datagen.sources import taco
    from tests.sources.test_taco import write_taco

    fx = write_taco(tmp_path)
    poses = next((tmp_path / "Object_Poses").rglob("tool_*.npy"))
    poses.write_bytes(poses.read_bytes()[:100])
    with pytest.raises(SourceError, match=r"'t'.*TACO object pose file .* could not be read"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "t")


def test_taco_shape_that_is_not_numbers_is_a_source_error(tmp_path):
    # was TypeError: float() argument must be ... not 'dict'
    import pickle

    from pkda_datagen.sources import taco
    from tests.sources.test_taco import write_taco

    fx = write_taco(tmp_path)
    with open(fx["seq"] / "right_hand_shape.pkl", "wb") as f:
        pickle.dump({"hand_shape": {"betas": 1}}, f)
    with pytest.raises(SourceError, match=r"'t'.*hand_shape must be a numeric array"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "t")


def _hold_with(tmp_path, edit_state=None, edit_misc=None):
    import torch

    from tests.sources.test_hold import write_hold

    fx = write_hold(tmp_path)
    ckpt = fx["run"] / "checkpoints" / "last.ckpt"
    if edit_state is not None:
        data = torch.load(ckpt, weights_only=False)
        edit_state(data["state_dict"])
        torch.save(data, ckpt)
    if edit_misc is not None:
        misc_path = fx["run"] / "misc" / "000200.npy"
        misc = np.load(misc_path, allow_pickle=True).item()
        edit_misc(misc)
        np.save(misc_path, misc, allow_pickle=True)
    return fx


def _load_hold(fx):
    from pkda_datagen.sources import hold

    return hold.load(hold.HoldInput(kind="hold", path=fx["run"], mano_model=fx["mano"]), "h")


OBJ = "model.nodes.object.server.object_model."


@pytest.mark.parametrize(
    "edit_state, message",
    [
        (
            lambda sd: sd.update({OBJ + "obj_scale": __import__("torch").zeros(0)}),
            "obj_scale must be one positive",
        ),  # IndexError
        (
            lambda sd: sd.update({"model.nodes.object.params.transl.weight": {"x": 1}}),
            "transl.weight must be a numeric",
        ),
    ],
)
def test_hold_checkpoint_values_of_the_wrong_kind_are_source_errors(tmp_path, edit_state, message):
    with pytest.raises(SourceError, match=rf"'h'.*{message}"):
        _load_hold(_hold_with(tmp_path, edit_state=edit_state))


@pytest.mark.parametrize(
    "edit_misc, message",
    [
        (
            lambda m: m.update(img_paths=None),
            "lacks 'img_paths'",
        ),  # was TypeError: not subscriptable
        (lambda m: m.update(img_paths=[]), "lacks 'img_paths'"),  # was IndexError
        (lambda m: m.pop("img_paths"), "lacks 'img_paths'"),  # was KeyError
        (
            lambda m: m.update(K=np.eye(3)),
            r"K must have shape \(4, 4\)",
        ),  # was ValueError from reshape
    ],
)
def test_hold_misc_of_the_wrong_layout_is_a_source_error(tmp_path, edit_misc, message):
    with pytest.raises(SourceError, match=rf"'h'.*{message}"):
        _load_hold(_hold_with(tmp_path, edit_misc=edit_misc))


@pytest.mark.parametrize(
    "keep", [0.3, 0.03]
)  # a cut pickle (EOFError) and a cut .npy header (SyntaxError)
def test_hold_cut_build_data_is_a_source_error(tmp_path, keep):
    fx = _hold_with(tmp_path)
    build = tmp_path / "data" / "ho_mug" / "build" / "data.npy"
    build.write_bytes(build.read_bytes()[: int(keep * build.stat().st_size)])
    with pytest.raises(SourceError, match=r"'h'.*HOLD build data .* could not be read"):
        _load_hold(fx)


@pytest.mark.parametrize(
    "field, value, message",
    [
        (
            "landmarks_px",
            np.zeros(3),
            "'landmarks_px' must be a float array of shape",
        ),  # was IndexError
        (
            "detected",
            np.ones(1, bool),
            "'landmarks_px' must be a float array of shape",
        ),  # was IndexError
        (
            "world_landmarks_m",
            "nan",
            "NaN or infinite values in frames marked detected",
        ),  # was LinAlgError
    ],
)
def test_video_tracker_output_is_checked(tmp_path, monkeypatch, field, value, message):
    import dataclasses

    from pkda_datagen.sources import video, video_tracking
    from tests.sources.test_video import fake_track, make_input, truth_joints_cam, write_inputs

    j_cam, _ = truth_joints_cam()

    def track(path, **_kw):
        t = fake_track(path, j_cam)
        if isinstance(value, str):
            w = t.world_landmarks_m.copy()
            w[5, 3, 1] = np.nan
            return dataclasses.replace(t, world_landmarks_m=w)
        return dataclasses.replace(t, **{field: value})

    monkeypatch.setattr(video_tracking, "track_video", track)
    with pytest.raises(SourceError, match=rf"'v'.*{message}"):
        video.load(make_input(write_inputs(tmp_path)), "v")


@pytest.mark.parametrize(
    "arrays, message",
    [
        (
            {"pose_cam": np.full((4, 4, 4), "x")},
            "pose_cam must be a numeric array",
        ),  # was ValueError from astype
        (
            {"pose_cam": np.tile(np.eye(4), (3, 1, 1)), "frame_index": np.array([0.0, 1.5, 3.0])},
            "whole video frame",
        ),
    ],
)
def test_video_object_track_of_the_wrong_kind_is_a_source_error(
    tmp_path, monkeypatch, arrays, message
):
    from pkda_datagen.sources import video, video_tracking
    from tests.sources.test_video import fake_track, make_input, truth_joints_cam, write_inputs

    j_cam, _ = truth_joints_cam()
    monkeypatch.setattr(video_tracking, "track_video", lambda path, **kw: fake_track(path, j_cam))
    fx = write_inputs(tmp_path)
    np.savez(tmp_path / "track.npz", **arrays)
    with pytest.raises(SourceError, match=rf"'v'.*{message}"):
        video.load(make_input(fx), "v")


def test_taco_without_object_poses_is_a_source_error(tmp_path):
    # was ValueError: cannot reshape array of size 0 (MANO posed with zero frames)
    from pkda_datagen.sources import taco
    from tests.sources.test_taco import write_taco

    fx = write_taco(tmp_path, n_obj=0)
    with pytest.raises(SourceError, match=r"'t'.*at least 2 of each are needed"):
        taco.load(taco.TacoInput(kind="taco", path=fx["seq"], mano_model=fx["mano"]), "t")


def test_grab_table_without_rows_is_a_source_error():
    # was IndexError: index 0 is out of bounds for axis 0 with size 0
    assert check_grab(grab_sequence([("empty", "table.params.transl", 0, None)])) == "error"


def test_hold_mesh_faces_of_the_wrong_shape_are_a_source_error(tmp_path):
    # was ValueError from trimesh: conversion only works on 1D/2D arrays
    import trimesh

    def edit(misc):
        mesh = misc["object_cano"]
        misc["object_cano"] = trimesh.Trimesh(
            mesh.vertices, np.zeros((0, 3), dtype=np.int64), process=False
        )

    with pytest.raises(SourceError, match=r"'h'.*no faces or faces that are not vertex indices"):
        _load_hold(_hold_with(tmp_path, edit_misc=edit))
