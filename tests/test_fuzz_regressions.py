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
    data = demo_bytes(([("truncate", "fps", 0)], [("flip", 0.9223117339188984, 64)]))
    with pytest.raises(DemonstrationError, match="truncated or not an .npz"):
        from pkda_datagen.demo import Demonstration

        Demonstration.load_bytes(data, "x.npz")


@pytest.mark.parametrize("field, value", [("object_mesh", 3), ("extra", [1, 2]), ("task", None),
                                          ("object_collision_meshes", "hull.stl")])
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


@pytest.mark.parametrize("leaf, value", [("framerate", ""), ("framerate", None),
                                         ("rhand.params.global_orient", {"a": 1}),
                                         ("object.params.transl", "text")])
def test_grab_fields_of_the_wrong_type_are_source_errors(leaf, value):
    # were ValueError / TypeError from float() and np.asarray deep in the reader
    assert check_grab(grab_sequence([("replace", leaf, 0, value)])) == "error"  # a project error naming the entry


def test_grab_nan_in_a_pose_is_named():
    data = grab_sequence([("nonfinite", "rhand.params.transl", 3, None)])
    from pkda_datagen.sources import grab, load_demonstration
    from tests.fuzz.targets import _grab_fixture

    fx = _grab_fixture()
    path = fx["path"].parent / "nan_case.npz"
    np.savez(path, **{k: v if isinstance(v, np.ndarray) else np.array(v, dtype=object) for k, v in data.items()})
    try:
        with pytest.raises(SourceError, match=r"'e'.*rhand.params.transl holds NaN"):
            load_demonstration(grab.GrabInput(kind="grab", path=path, mano_model=fx["mano"], fps=None), "e")
    finally:
        path.unlink()


@pytest.mark.parametrize("mutation", [
    ("meta", "num_frames", "replace", None),      # was TypeError from int(None)
    ("meta", "num_frames", "replace", -3),        # was ValueError: negative dimensions
    ("meta", "serials", "replace", None),         # was TypeError: 'NoneType' object is not iterable
    ("meta", "mano_sides", "replace", None),      # was TypeError from list(None)
    ("meta", "ycb_ids", "replace", ["", ":"]),    # was ValueError from int('')
    ("meta", "extrinsics", "replace", "x" * 300),  # was OSError: File name too long
])
def test_dexycb_meta_of_the_wrong_type_is_a_source_error(mutation):
    from tests.fuzz.targets import check_dexycb

    assert check_dexycb([mutation]) == "error"  # a project error naming the entry
