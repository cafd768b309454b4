"""The shared-context renderer draws what ``mujoco.Renderer`` draws, colour and depth."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from pkda_datagen.hands import load_hand
from pkda_datagen.offscreen import _OFF_FLAGS, OffscreenRenderer, render_frame, shared_gl_context


@pytest.fixture(scope="module")
def model_data():
    model = load_hand("adroit").build_spec().compile()
    model.vis.quality.offsamples = 0
    data = mujoco.MjData(model)
    data.qpos[:] = 0.3 * (model.jnt_range[:, 0] + model.jnt_range[:, 1])
    mujoco.mj_kinematics(model, data)
    return model, data


def _free_camera(model) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    cam.azimuth, cam.elevation, cam.distance = 140.0, -25.0, 0.6
    return cam


def _reference(model, data, camera, depth: bool, size=(96, 128)) -> np.ndarray:
    with mujoco.Renderer(model, *size) as renderer:
        renderer.update_scene(data, camera=camera)
        for flag in _OFF_FLAGS:
            renderer.scene.flags[flag] = 0
        if depth:
            renderer.enable_depth_rendering()
        return renderer.render().copy()


def test_colour_equals_mujoco_renderer(model_data):
    model, data = model_data
    camera = _free_camera(model)
    ours = OffscreenRenderer(model, 96, 128)
    try:
        frame = render_frame(ours, data, camera)
    finally:
        ours.close()
    reference = _reference(model, data, camera, depth=False)
    assert frame.shape == (96, 128, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0  # the hand is in view, not an empty image
    np.testing.assert_array_equal(frame, reference)


def test_depth_equals_mujoco_renderer(model_data):
    model, data = model_data
    camera = _free_camera(model)
    ours = OffscreenRenderer(model, 96, 128)
    try:
        ours.update_scene(data, camera)
        ours.enable_depth_rendering()
        depth = ours.render()
    finally:
        ours.close()
    reference = _reference(model, data, camera, depth=True)
    assert depth.dtype == np.float32 and depth.shape == (96, 128)
    assert 0.1 < float(depth.min()) < 1.0  # the hand, about 0.6 m away
    np.testing.assert_allclose(depth, reference, rtol=1e-6)


def test_renderers_share_one_context_and_close_cleanly(model_data):
    model, data = model_data
    first = OffscreenRenderer(model, 96, 128)
    first.close()
    second = OffscreenRenderer(model, 64, 64)
    try:
        assert render_frame(second, data, _free_camera(model)).shape == (64, 64, 3)
    finally:
        second.close()
    assert shared_gl_context() is shared_gl_context()
    with pytest.raises(RuntimeError, match="after close"):
        first.render()


def test_renderers_of_two_sizes_used_in_turn_each_draw_their_own_frame(model_data):
    model, data = model_data
    near, far = _free_camera(model), _free_camera(model)
    far.distance = 1.5
    small, large = OffscreenRenderer(model, 48, 64), OffscreenRenderer(model, 96, 128)
    try:
        for _ in range(2):  # the second round would read the other renderer's buffer if shared
            np.testing.assert_array_equal(
                render_frame(small, data, near), _reference(model, data, near, False, (48, 64))
            )
            np.testing.assert_array_equal(
                render_frame(large, data, far), _reference(model, data, far, False, (96, 128))
            )
    finally:
        small.close()
        large.close()


def test_a_renderer_refuses_another_thread(model_data):
    import threading

    model, data = model_data
    renderer = OffscreenRenderer(model, 48, 64)
    errors: list[Exception] = []

    def other() -> None:
        try:
            render_frame(renderer, data, _free_camera(model))
        except RuntimeError as exc:
            errors.append(exc)

    thread = threading.Thread(target=other)
    thread.start()
    thread.join()
    renderer.close()
    assert errors and "thread that made it" in str(errors[0])


def test_unknown_camera_lists_the_models_cameras(model_data):
    model, data = model_data
    renderer = OffscreenRenderer(model, 64, 64)
    try:
        with pytest.raises(ValueError, match="has no camera 'nope'"):
            renderer.update_scene(data, "nope")
    finally:
        renderer.close()


def test_image_larger_than_the_offscreen_buffer_is_refused(model_data):
    model, _ = model_data
    with pytest.raises(ValueError, match="offscreen buffer"):
        OffscreenRenderer(model, 64, int(model.vis.global_.offwidth) + 1)
