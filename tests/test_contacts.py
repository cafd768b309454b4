"""The grip's margin (:func:`pkda_datagen.contacts.grip`) on hand-made pinches: two fixed spheres
("thumb" and "finger") pressing a free box."""

import mujoco
import numpy as np
import pytest

from pkda_datagen.contacts import grip
from pkda_datagen.scene import Scene


def _pinch(
    finger_angle_deg: float, gravity: bool, press_m: float, friction: float = 1.0
) -> tuple[Scene, mujoco.MjData]:
    """A 4 cm box at the origin, the thumb sphere pressing its -x face, the finger sphere pressing
    the face at ``finger_angle_deg`` from the thumb about z (180: the +x face, an antipodal pinch;
    90: the +y face), each ``press_m`` into it."""
    a = np.radians(finger_angle_deg)
    r, half = 0.01, 0.02
    thumb = (-(half + r - press_m), 0.0, 0.0)
    direction = np.array([-np.cos(a), -np.sin(a), 0.0])  # thumb at angle 0 on the -x side
    finger = tuple(direction * (half + r - press_m))
    xml = f"""
<mujoco>
  <option gravity="0 0 {-9.81 if gravity else 0}" timestep="0.002" cone="elliptic" impratio="10"/>
  <worldbody>
    <geom name="thumb" type="sphere" size="{r}" pos="{thumb[0]} {thumb[1]} {thumb[2]}"
          friction="{friction} 0.005 0.0001"/>
    <geom name="finger" type="sphere" size="{r}" pos="{finger[0]} {finger[1]} {finger[2]}"
          friction="{friction} 0.005 0.0001"/>
    <body name="object">
      <freejoint/>
      <geom name="box" type="box" size="{half} {half} {half}" mass="0.3" condim="4"
            friction="{friction} 0.005 0.0001"/>
    </body>
  </worldbody>
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    geom = {model.geom(i).name: i for i in range(model.ngeom)}
    scene = Scene(
        model=model,
        hand=None,  # type: ignore[arg-type]  # grip reads the model and the geom sets only
        object_body=model.body("object").id,
        object_qpos_adr=0,
        object_dof_adr=0,
        table_geom=-1,
        hand_joint_ids=[],
        hand_qpos_adr=np.zeros(0, int),
        hand_dof_adr=np.zeros(0, int),
        hand_actuator_ids=[],
        wrist_body=0,  # the world: grip does not read it
        object_geoms={geom["box"]},
        hand_geoms={geom["thumb"], geom["finger"]},
        tip_body_geoms=[{geom["thumb"]}, {geom["finger"]}],
    )
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return scene, data


def test_an_antipodal_pinch_without_load_is_opposed_and_far_from_sliding():
    scene, data = _pinch(180.0, gravity=False, press_m=0.001)
    g = grip(scene, data, scene.tip_body_geoms[0])
    assert g.opposition_deg == pytest.approx(180.0, abs=1.0)
    assert g.friction_use < 0.05


def test_a_pinch_on_adjacent_faces_is_at_a_right_angle():
    scene, data = _pinch(90.0, gravity=False, press_m=0.001)
    assert grip(scene, data, scene.tip_body_geoms[0]).opposition_deg == pytest.approx(90.0, abs=1.0)


def test_a_light_pinch_under_gravity_slides_at_the_edge_of_the_friction_cone():
    scene, data = _pinch(180.0, gravity=True, press_m=0.0002, friction=0.02)
    for _ in range(20):  # 40 ms: sliding, still between the spheres
        mujoco.mj_step(scene.model, data)
    assert data.qpos[2] < -0.001  # the box slid down between the spheres
    assert grip(scene, data, scene.tip_body_geoms[0]).friction_use == pytest.approx(1.0, abs=0.05)


def test_no_contact_gives_nan():
    scene, data = _pinch(180.0, gravity=False, press_m=-0.01)  # spheres 1 cm off the faces
    g = grip(scene, data, scene.tip_body_geoms[0])
    assert np.isnan(g.friction_use) and np.isnan(g.opposition_deg)
