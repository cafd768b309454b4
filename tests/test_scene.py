"""Scene composition and a short physics check on a real GRAB object."""

import mujoco
import numpy as np
import pytest
import trimesh

from pkda_datagen.hands import load_hand
from pkda_datagen.objects import ObjectSettings, object_geometry
from pkda_datagen.scene import OBJECT_BODY, SimSettings, build_scene, object_mass_kg
from pkda_datagen.sources import load_demonstration
from pkda_datagen.sources.grab_myodm import GrabMyoDMInput


@pytest.fixture(scope="module")
def mug_scene():
    demo = load_demonstration(GrabMyoDMInput(kind="grab-myodm", task="mug_drink3"), "t")
    geo = object_geometry(demo.object_mesh, demo.object_collision_meshes, ObjectSettings())
    scene = build_scene(
        load_hand("adroit"),
        geo,
        ObjectSettings(),
        SimSettings(),
        demo.object_pos_world[0],
        demo.object_quat_wxyz[0],
    )
    return scene, demo


def test_scene_indices(mug_scene):
    scene, _ = mug_scene
    m = scene.model
    assert len(scene.hand_joint_ids) == 30 and len(scene.actuator_names) == 30
    assert scene.joint_names[:6] == ["ARTx", "ARTy", "ARTz", "ARRx", "ARRy", "ARRz"]
    assert len(scene.object_geoms) >= 14  # coacd's hulls of the mug (MyoDM ships 14)
    assert all(m.geom_bodyid[g] == m.body(OBJECT_BODY).id for g in scene.object_geoms)
    assert len(scene.tip_site_ids) == 5 and all(scene.tip_body_geoms)


def test_object_mass_is_the_solid_mesh_mass(mug_scene):
    """coacd's hulls partition the mesh, so the mass is the solid's plus what convexity adds;
    MyoDM's shipped hulls overlap and nearly double the mug (``hulls: auto``)."""
    scene, demo = mug_scene
    density = ObjectSettings().density
    solid_kg = trimesh.load(demo.object_mesh, force="mesh").volume * density
    mass_kg = scene.model.body_subtreemass[scene.model.body(OBJECT_BODY).id]
    assert solid_kg <= mass_kg < 1.2 * solid_kg
    shipped = object_geometry(
        demo.object_mesh, demo.object_collision_meshes, ObjectSettings(hulls="auto")
    )
    shipped_model = build_scene(
        load_hand("adroit"),
        shipped,
        ObjectSettings(hulls="auto"),
        SimSettings(),
        demo.object_pos_world[0],
        demo.object_quat_wxyz[0],
    ).model
    shipped_kg = shipped_model.body_subtreemass[shipped_model.body(OBJECT_BODY).id]
    assert shipped_kg > 1.5 * solid_kg
    # the object alone (tools/object_masses.py) compiles to the scene's object mass
    assert object_mass_kg(shipped, ObjectSettings(hulls="auto")) == pytest.approx(shipped_kg)
    geo = object_geometry(demo.object_mesh, demo.object_collision_meshes, ObjectSettings())
    assert object_mass_kg(geo, ObjectSettings()) == pytest.approx(mass_kg)


def _parked_with_mug(model: mujoco.MjModel, scene, demo) -> mujoco.MjData:
    """The hand parked 1 m up, the mug at its first demonstration pose."""
    d = mujoco.MjData(model)
    d.qpos[scene.hand_qpos_adr[2]] = 1.0
    d.ctrl[:] = 0
    d.ctrl[scene.actuator_names.index("act_ARTz")] = 1.0
    oq = scene.object_qpos_adr
    d.qpos[oq : oq + 3] = demo.object_pos_world[0]
    d.qpos[oq + 3 : oq + 7] = demo.object_quat_wxyz[0]
    return d


def test_object_rests_on_table(mug_scene):
    scene, demo = mug_scene
    m = scene.model
    d = _parked_with_mug(m, scene, demo)
    oq = scene.object_qpos_adr
    for _ in range(500):
        mujoco.mj_step(m, d)
    drift = np.linalg.norm(d.qpos[oq : oq + 3] - demo.object_pos_world[0])
    assert drift < 0.005, drift
    assert np.isfinite(d.qpos).all()


@pytest.fixture(scope="module")
def soft_mug_scene(mug_scene):
    """The mug scene with each model's own contacts (``sim.contact_solref: null``)."""
    _, demo = mug_scene
    geo = object_geometry(demo.object_mesh, demo.object_collision_meshes, ObjectSettings())
    return build_scene(
        load_hand("adroit"),
        geo,
        ObjectSettings(),
        SimSettings(contact_solref=None),
        demo.object_pos_world[0],
        demo.object_quat_wxyz[0],
    )


def test_contact_solref_sets_every_geom(mug_scene, soft_mug_scene):
    """``sim.contact_solref`` replaces every geom's solref (hand, object, table), so each contact
    pair gets exactly it; a time constant under two timesteps is refused when the settings are
    made, naming the field."""
    model = mug_scene[0].model  # built with the default settings
    assert SimSettings().contact_solref == (0.004, 1.0)  # the default: two timesteps
    np.testing.assert_array_equal(model.geom_solref, np.tile([0.004, 1.0], (model.ngeom, 1)))
    own = soft_mug_scene.model
    np.testing.assert_array_equal(own.geom_solref, np.tile([0.02, 1.0], (own.ngeom, 1)))
    with pytest.raises(ValueError, match="contact_solref"):
        SimSettings(contact_solref=(0.003, 1.0))
    assert SimSettings(timestep=0.001, contact_solref=(0.003, 1.0)).contact_solref == (0.003, 1.0)


def _pressed_penetration_m(model: mujoco.MjModel, scene, demo, push_n: float) -> float:
    """The mug pushed onto the table with ``push_n`` newtons for 0.5 s (hand parked): the deepest
    object-table contact."""
    d = _parked_with_mug(model, scene, demo)
    d.xfrc_applied[scene.object_body, 2] = -push_n
    for _ in range(250):
        mujoco.mj_step(model, d)
    table = scene.table_geom
    depths = [
        -d.contact[i].dist
        for i in range(d.ncon)
        if table in (d.contact[i].geom1, d.contact[i].geom2)
        and scene.object_body
        in (model.geom_bodyid[d.contact[i].geom1], model.geom_bodyid[d.contact[i].geom2])
    ]
    assert depths and np.isfinite(d.qpos).all()
    return float(max(depths))


def test_default_contacts_resist_a_squeeze(mug_scene, soft_mug_scene):
    """A grasp squeezes with tens of newtons.  Pressed onto the table with 50 N, the mug sinks an
    order of magnitude less with the default solref (two timesteps: a stiffness 25x MuJoCo's
    0.02 s) than with MuJoCo's own (measured here: 0.04 against 0.48 mm).  The depth also depends
    on the force and the bodies' masses: in a held cup, Adroit's fingertips sank 10-12 mm with the
    soft contacts (docs/hold.md)."""
    scene, demo = mug_scene
    stiff = _pressed_penetration_m(scene.model, scene, demo, 50.0)
    soft = _pressed_penetration_m(soft_mug_scene.model, soft_mug_scene, demo, 50.0)
    assert stiff < 0.0002, stiff
    assert soft > 5 * stiff, (soft, stiff)
