"""write_recording: write an .rrd and read it back with rerun.dataframe."""

from __future__ import annotations

import time

import mujoco
import numpy as np
import pytest

from pkda_datagen.errors import ExportError
from pkda_datagen.export.rerun import (
    geom_mesh,
    write_recording,
    wxyz_to_xyzw,
)
from pkda_datagen.metrics import MetricsConfig, intention_timeline, judge
from pkda_datagen.poses import quat_geodesic_rad

from . import FINGERS, make_episode, make_model, make_verdict

rr = pytest.importorskip("rerun")
rdf = pytest.importorskip("rerun.dataframe")


def _entities(rec) -> set[str]:
    return {c.entity_path for c in rec.schema().component_columns()}


def _rows(rec, entity: str) -> int:
    return rec.view(index="time", contents=entity).select().read_all().num_rows


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    model = make_model()
    episode = make_episode(num_steps=40, fps=20.0)
    verdict = make_verdict(tsr_success=False, dtw=0.42)
    path = tmp_path_factory.mktemp("rrd") / "sub" / "entry-1.rrd"
    human_contacts = np.array([[0.1, 0.0, 0.05], [0.11, 0.01, 0.06]])
    out = write_recording(
        path, model, episode, verdict, "entry-1", human_contacts_world=human_contacts
    )
    return out, model, episode


def test_file_written_and_nonempty(recording):
    path, _, _ = recording
    assert path.is_file() and path.stat().st_size > 1000
    rec = rdf.load_recording(path)
    assert rec.recording_id() == "entry-1"
    assert rec.application_id() == "pkda-datagen"


def test_expected_entities(recording):
    path, model, episode = recording
    ents = _entities(rdf.load_recording(path))
    expected = {
        "/world/bodies/palm",
        "/world/bodies/finger",
        "/world/bodies/fingertip",
        "/world/bodies/object",
        "/world/bodies/object/geom_7_object_mesh",
        "/world/bodies/palm/geom_1_palm_box",
        "/world/bodies/world/geom_0_floor",
        "/world/object_sim",
        "/world/object_ref",
        "/world/object_ref/geom_7_object_mesh",  # ghost of the auto-detected object body
        "/world/object_offset",
        "/world/fingertips/human",
        "/world/fingertips/robot",
        "/world/fingertips/error",
        "/world/contacts",
        "/world/human_contacts",
        "/errors/object_pos_m",
        "/errors/object_rot_deg",
        "/intentions/human",
        "/intentions/robot",
        "/verdict",
        "/log",
    } | {f"/errors/fingertip_mm/{f}" for f in FINGERS}
    missing = expected - ents
    assert not missing, f"missing entities {sorted(missing)}"
    # the palm's collision boxes (group 0 beside a visual-only geom, and group 3) are not drawn
    assert not any("palm_collision" in e or "palm_hidden" in e for e in ents)


def test_row_counts_follow_the_episode(recording):
    path, _, episode = recording
    rec = rdf.load_recording(path)
    S = episode.num_steps
    for ent in (
        "/world/bodies/palm",
        "/world/bodies/object",
        "/world/fingertips/human",
        "/errors/object_rot_deg",
    ):
        assert _rows(rec, ent) == S, ent
    windows, _ = intention_timeline(
        episode.time_s,
        episode.object_pos_world,
        episode.object_quat_wxyz,
        episode.control_rate_hz,
        MetricsConfig(),
    )
    assert _rows(rec, "/intentions/robot") == len(windows)  # one point per judge window


def _seconds(values) -> list[float]:
    return [v.total_seconds() if hasattr(v, "total_seconds") else v / 1e9 for v in values]


def test_intention_times_are_the_judges_window_times(tmp_path):
    # the judge windows at the TSR rate (the demonstration's fps), not at the control rate
    model = make_model()
    episode = make_episode(num_steps=60, fps=50.0)
    cfg = MetricsConfig()
    verdict = judge(episode, cfg, tsr_rate_hz=25.0)
    path = write_recording(tmp_path / "i.rrd", model, episode, verdict, "i", metrics=cfg)
    rec = rdf.load_recording(path)
    for name, pos, quat in (
        ("human", episode.ref_object_pos_world, episode.ref_object_quat_wxyz),
        ("robot", episode.object_pos_world, episode.object_quat_wxyz),
    ):
        want_t, want_labels = intention_timeline(episode.time_s, pos, quat, 25.0, cfg)
        table = rec.view(index="time", contents=f"/intentions/{name}").select().read_all()
        assert _seconds(table.column("time").to_pylist()) == pytest.approx(list(want_t))
        got = np.array(table.column(f"/intentions/{name}:Scalars:scalars").to_pylist()).ravel()
        np.testing.assert_array_equal(got, want_labels)
    # 60 steps at 50 Hz = 1.18 s -> 30 frames at 25 Hz -> windows of 10 frames every 5: starts 0, 5, .., 20
    np.testing.assert_allclose(want_t, [0.18, 0.38, 0.58, 0.78, 0.98])


def test_body_transform_matches_kinematics(recording):
    path, model, episode = recording
    rec = rdf.load_recording(path)
    table = rec.view(index="time", contents="/world/bodies/fingertip").select().read_all()
    trans = np.array(
        table.column("/world/bodies/fingertip:Transform3D:translation").to_pylist()
    ).reshape(-1, 3)
    quat = np.array(
        table.column("/world/bodies/fingertip:Transform3D:quaternion").to_pylist()
    ).reshape(-1, 4)
    data = mujoco.MjData(model)
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "fingertip")
    for t in (0, 17, episode.num_steps - 1):
        data.qpos[:] = episode.sim_qpos[t]
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(trans[t], data.xpos[bid], atol=1e-6)
        np.testing.assert_allclose(quat[t], wxyz_to_xyzw(data.xquat[bid]), atol=1e-6)


def test_helpers():
    q = np.array([[1.0, 0, 0, 0]])
    qz90 = np.array([[np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]])
    np.testing.assert_allclose(np.degrees(quat_geodesic_rad(q, qz90)), [90.0], atol=1e-9)
    np.testing.assert_allclose(np.degrees(quat_geodesic_rad(qz90, -qz90)), [0.0], atol=1e-6)
    np.testing.assert_allclose(wxyz_to_xyzw(qz90), [[0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]])
    model = make_model()
    for gid in range(model.ngeom):
        verts, faces = geom_mesh(model, gid)
        assert verts.ndim == 2 and verts.shape[1] == 3 and faces.max() < len(verts)


def test_shape_errors(tmp_path):
    model = make_model()
    episode = make_episode(num_steps=10, fps=20.0)
    episode.sim_qpos = episode.sim_qpos[:, :-1]
    path = tmp_path / "bad.rrd"
    with pytest.raises(ExportError, match="sim_qpos"):
        write_recording(path, model, episode, make_verdict(), "bad")
    assert not path.exists()


def test_many_bodies_is_fast(tmp_path):
    """~60 bodies x 300 steps must take a few seconds at most."""
    bodies = "".join(
        f'<body name="b{i}" pos="{0.01 * i} 0 0.1"><joint name="j{i}" type="hinge" axis="0 0 1"/>'
        f'<geom type="capsule" size="0.005 0.01"/></body>'
        for i in range(60)
    )
    model = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{bodies}</worldbody></mujoco>")
    base = make_episode(num_steps=300, fps=30.0, image_shape=None)
    base.sim_qpos = np.sin(np.linspace(0, 3, 300))[:, None] * np.ones((1, model.nq))
    start = time.perf_counter()
    write_recording(tmp_path / "big.rrd", model, base, make_verdict(), "big")
    elapsed = time.perf_counter() - start
    print(f"60 bodies x 300 steps: {elapsed:.3f} s")
    assert elapsed < 5.0, f"took {elapsed:.2f} s"
    rec = rdf.load_recording(tmp_path / "big.rrd")
    assert _rows(rec, "/world/bodies/b59") == 300


def test_a_lost_hold_is_marked_on_the_timeline(tmp_path):
    model = make_model()
    episode = make_episode(num_steps=40, fps=20.0)
    episode.fingertip_force_n = np.linspace(0.0, 3.0, 40)[:, None] * np.ones((1, len(FINGERS)))
    verdict = make_verdict(tsr_success=True)
    verdict.sr_follow, verdict.drop_time_s, verdict.drop_cause = False, 1.0, "dropped"
    path = write_recording(tmp_path / "drop.rrd", model, episode, verdict, "drop")
    rec = rdf.load_recording(path)
    ents = _entities(rec)
    assert {"/world/drop", "/hold/held", "/hold/contact_points"} <= ents
    assert {f"/contacts/force_n/{f}" for f in FINGERS} <= ents
    assert _rows(rec, "/hold/held") == episode.num_steps
    table = rec.view(index="time", contents="/world/drop").select().read_all()
    assert table.num_rows == 1
    times = table.column("time").to_pylist()
    assert [t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9 for t in times] == [
        pytest.approx(1.0)
    ]
    forces = rec.view(index="time", contents=f"/contacts/force_n/{FINGERS[0]}").select().read_all()
    assert forces.num_rows == episode.num_steps


def test_the_grip_margin_is_plotted_where_the_hand_touches(tmp_path):
    model = make_model()
    episode = make_episode(num_steps=40, fps=20.0)
    use = np.linspace(0.2, 1.0, 40)
    use[30:] = np.nan  # the hand let go
    episode.grip_friction_use = use
    episode.grip_opposition_deg = np.where(np.isnan(use), np.nan, 150.0)
    path = write_recording(tmp_path / "grip.rrd", model, episode, make_verdict(), "grip")
    rec = rdf.load_recording(path)
    assert {"/hold/friction_use", "/hold/opposition_deg"} <= _entities(rec)
    assert _rows(rec, "/hold/friction_use") == 30  # no point without contact
    assert _rows(rec, "/hold/opposition_deg") == 30


def test_a_held_episode_has_no_drop_marker(recording):
    path, _, _ = recording
    assert "/world/drop" not in _entities(rdf.load_recording(path))
