"""adapt.env.distal_contacts: "within phi" of the object means the surfaces' distance, not the
bounding spheres' (paper eq. 7, 10, 11: r_con and HT)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pkda_datagen.adapt.env import distal_contacts

PHI_M = 0.002
BOX_HALF_M = 0.05  # the object: a cube whose bounding sphere reaches 36.6 mm past its faces
TIP_RADIUS_M = 0.01


def _scene(gap_m: float) -> tuple[mujoco.MjModel, mujoco.MjData]:
    """A fingertip sphere whose surface is ``gap_m`` from the cube's +x face (negative: inside)."""
    x = BOX_HALF_M + TIP_RADIUS_M + gap_m
    xml = f"""
    <mujoco><worldbody>
      <geom name="object" type="box" size="{BOX_HALF_M} {BOX_HALF_M} {BOX_HALF_M}"/>
      <geom name="tip" type="sphere" size="{TIP_RADIUS_M}" pos="{x} 0 0"/>
    </worldbody></mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _within_phi(gap_m: float) -> bool:
    model, data = _scene(gap_m)
    tip = [np.array([model.geom("tip").id])]
    obj = np.array([model.geom("object").id])
    return bool(distal_contacts(model, data, tip, obj, PHI_M)[0])


@pytest.mark.parametrize("gap_m", [-0.003, 0.0, 0.001, 0.0019])
def test_a_fingertip_on_or_within_phi_of_the_object_counts(gap_m):
    assert _within_phi(gap_m)


@pytest.mark.parametrize("gap_m", [0.0021, 0.005, 0.01, 0.03])
def test_a_fingertip_inside_the_bounding_sphere_but_farther_than_phi_does_not(gap_m):
    # every one of these passes the bounding-sphere test (36.6 mm of slack past the face)
    model, data = _scene(gap_m)
    centre_gap = np.linalg.norm(data.geom_xpos[1] - data.geom_xpos[0]) - model.geom_rbound.sum()
    assert centre_gap <= PHI_M
    assert not _within_phi(gap_m)


def test_a_fingertip_beyond_the_bounding_sphere_does_not():
    assert not _within_phi(0.05)
