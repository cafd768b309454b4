"""Hands described by hands/<name>.yaml: loading, error messages, YAML-only hands."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)

import mujoco
import numpy as np
import pytest
import yaml

from pkda_datagen.errors import HandError
from pkda_datagen.hand_config import HANDS_DIR, available_hands
from pkda_datagen.hands import PALM_FRAME_AT_MOUNT_ZERO, load_hand
from pkda_datagen.palm import palm_frame

HANDS = ("adroit", "allegro", "leap")


@pytest.mark.parametrize("name", HANDS)
def test_every_shipped_hand_loads(name: str) -> None:
    hand = load_hand(name)
    model = hand.compile()
    assert hand.name == name
    assert hand.hand_joint_names[:6] == hand.mount_joints
    assert "thumb" in hand.mapped_fingers
    for finger in hand.mapped_fingers:
        model.site(hand.tip_site(finger))  # raises KeyError if missing
    for which in ("wrist", "index_mcp", "ring_mcp"):
        model.site(hand.palm_site(which))
    assert set(HANDS) <= set(available_hands())


def test_unknown_hand_lists_valid_names() -> None:
    with pytest.raises(HandError) as err:
        load_hand("alegro")
    message = str(err.value)
    assert "'alegro'" in message and "Did you mean allegro" in message
    for name in HANDS:
        assert name in message


def test_wrong_fingertip_body_names_key_and_suggests(tmp_path: Path) -> None:
    config = yaml.safe_load((HANDS_DIR / "allegro.yaml").read_text())
    config["fingertips"]["index"]["body"] = "ff_tipp"
    path = tmp_path / "allegro_typo.yaml"
    # A menagerie model path is resolved from $MENAGERIE_ROOT, so the copy works anywhere.
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(HandError) as err:
        load_hand(str(path))
    message = str(err.value)
    assert "fingertips.index.body" in message
    assert "'ff_tipp'" in message
    assert "Did you mean ff_tip" in message


def adroit_four_finger_yaml(tmp_path: Path) -> Path:
    """Adroit with the little finger left out: a new hand made only of YAML."""
    config = yaml.safe_load((HANDS_DIR / "adroit.yaml").read_text())
    config["name"] = "adroit4"
    del config["fingertips"]["little"]
    config["fingers_left_out"] = ["little"]
    path = tmp_path / "adroit4.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def test_yaml_only_hand_builds(tmp_path: Path) -> None:
    hand = load_hand(str(adroit_four_finger_yaml(tmp_path)))
    assert hand.name == "adroit4"
    assert hand.mapped_fingers == ["thumb", "index", "middle", "ring"]


def test_finger_both_mapped_and_left_out_is_rejected(tmp_path: Path) -> None:
    config = yaml.safe_load((HANDS_DIR / "adroit.yaml").read_text())
    config["fingers_left_out"] = ["little"]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(config))
    with pytest.raises(HandError, match="both mapped and left out"):
        load_hand(str(path))


def _palm_frame_at_mount_zero(hand) -> np.ndarray:
    model = hand.compile()
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return palm_frame(
        *[data.site(hand.palm_site(w)).xpos for w in ("wrist", "index_mcp", "ring_mcp")]
    )


@pytest.mark.parametrize("name", ["allegro", "leap"])
def test_align_palm_turns_the_palm_to_the_common_frame(name: str, tmp_path: Path) -> None:
    data = yaml.safe_load((HANDS_DIR / f"{name}.yaml").read_text())
    data["model"]["file"] = str(Path(os.environ["MENAGERIE_ROOT"]) / data["model"]["file"])
    data["model"]["source"] = "path"
    frames = {}
    for align in (True, False):
        data["mount"]["align_palm"] = align
        path = tmp_path / f"{name}_{align}.yaml"
        path.write_text(yaml.safe_dump(data))
        frames[align] = _palm_frame_at_mount_zero(load_hand(str(path)))
    np.testing.assert_allclose(frames[True], PALM_FRAME_AT_MOUNT_ZERO, atol=1e-9)
    # without it the Menagerie orientation is kept: distal along +x, 90 degrees from the common frame
    assert frames[False][:, 1] @ np.array([1.0, 0.0, 0.0]) > 0.99


def test_adroit_already_faces_the_common_frame() -> None:
    frame = _palm_frame_at_mount_zero(load_hand("adroit"))
    angle = np.degrees(
        np.arccos(np.clip((np.trace(frame @ PALM_FRAME_AT_MOUNT_ZERO.T) - 1) / 2, -1, 1))
    )
    assert angle < 5.0


def _adroit_variant(tmp_path: Path, **changes) -> Path:
    config = yaml.safe_load((HANDS_DIR / "adroit.yaml").read_text())
    for key, value in changes.items():
        if isinstance(value, dict):
            config[key].update(value)
        else:
            config[key] = value
    path = tmp_path / "variant.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


def _hand_hand_contacts(model: mujoco.MjModel, qpos: np.ndarray) -> int:
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)
    bodies = [
        model.body(model.geom_bodyid[g]).name
        for c in data.contact[: data.ncon]
        for g in (c.geom1, c.geom2)
    ]
    return sum(
        a.startswith("hand/") and b.startswith("hand/") for a, b in zip(bodies[::2], bodies[1::2])
    )


def test_self_collision_off_keeps_the_fingers_apart_only(tmp_path: Path) -> None:
    # index and middle fingers splayed into each other: with self-collision their links touch
    hand_on = load_hand("adroit")
    hand_off = load_hand(str(_adroit_variant(tmp_path, self_collision=False)))
    models = {"on": hand_on.compile(), "off": hand_off.compile()}
    qpos = models["on"].qpos0.copy()
    for name, value in (
        ("hand/FFJ3", -0.44),
        ("hand/MFJ3", 0.44),
        ("hand/FFJ2", 1.2),
        ("hand/MFJ2", 1.2),
    ):
        qpos[models["on"].joint(name).qposadr[0]] = value
    assert _hand_hand_contacts(models["on"], qpos) > 0
    assert _hand_hand_contacts(models["off"], qpos) == 0
    assert (
        models["off"].ngeom == models["on"].ngeom
    )  # nothing removed, the object still meets every geom


def test_mount_armature_is_on_the_hinges_only(tmp_path: Path) -> None:
    hand = load_hand(str(_adroit_variant(tmp_path, mount={"armature_rotation": 0.005})))
    model = hand.compile()
    armature = {n: float(model.dof_armature[model.joint(n).dofadr[0]]) for n in hand.mount_joints}
    assert armature == {
        "ARTx": 0.0,
        "ARTy": 0.0,
        "ARTz": 0.0,
        "ARRx": 0.005,
        "ARRy": 0.005,
        "ARRz": 0.005,
    }
