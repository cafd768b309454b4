"""Camera frames of a recorded Episode, rendered after the fact from its ``sim_qpos``.

Rendering depends only on the positions, so the export stage can render any
camera at any size without re-running the simulation.  Headless via
``MUJOCO_GL=egl``; shadows, reflections, skybox and multisampling are off (the
difference between ~20 and ~1400 frames per second on a CPU).
"""

from __future__ import annotations

import mujoco
import numpy as np

from pkda_datagen.scene import SimSettings

_FAST_OFF = (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX)


def render_episode(model: mujoco.MjModel, sim: SimSettings, sim_qpos: np.ndarray) -> np.ndarray:
    """(S, H, W, 3) uint8 frames of ``sim.camera_name`` for each row of ``sim_qpos``."""
    model.vis.quality.offsamples = 0
    data = mujoco.MjData(model)
    frames = np.zeros((len(sim_qpos), sim.image_height, sim.image_width, 3), dtype=np.uint8)
    renderer = mujoco.Renderer(model, sim.image_height, sim.image_width)
    try:
        for i, qpos in enumerate(sim_qpos):
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            renderer.update_scene(data, camera=sim.camera_name)
            for flag in _FAST_OFF:
                renderer.scene.flags[flag] = 0
            frames[i] = renderer.render()
    finally:
        renderer.close()
    return frames
