"""Offscreen rendering on one GL context per process and thread.

``mujoco.Renderer`` makes a new GL context for every renderer, and MuJoCo's render context
(``MjrContext``: shaders, the model's meshes and textures) takes about 0.4 s to make on a fresh
GL context here, against 0.1 s on one already used (EGL on the CPU).  A worker renders one
renderer per entry, so that difference was a fifth of a short entry's time.
:class:`OffscreenRenderer` draws the same pixels as ``mujoco.Renderer`` (``tests/test_offscreen.py``)
on one context per process and thread (:func:`shared_gl_context`), which lives until the
process ends.

Every renderer here has shadows, reflections, the skybox and multisampling off: the difference
between ~20 and ~1400 frames per second on a CPU.
"""

from __future__ import annotations

import os
import threading
from typing import Any

import mujoco
import numpy as np

_contexts: dict[tuple[int, int], Any] = {}  # (process, thread) -> its GL context
_contexts_lock = threading.Lock()


def shared_gl_context() -> Any:
    """This thread's GL context (``MUJOCO_GL`` picks EGL, OSMesa or GLFW), made on first use and
    current on return.  One per process and thread: a GL context is current in one thread at a
    time, and a forked child must not reuse its parent's."""
    key = (os.getpid(), threading.get_ident())
    with _contexts_lock:
        context = _contexts.get(key)
        if context is None:
            from mujoco import gl_context

            factory = getattr(gl_context, "GLContext", None)
            if factory is None:
                raise RuntimeError(
                    "no GL backend for offscreen rendering (MUJOCO_GL="
                    f"{os.environ.get('MUJOCO_GL', '')!r}): set MUJOCO_GL=egl (or osmesa)"
                )
            context = factory(64, 64)  # the size of no framebuffer we draw to
            _contexts[key] = context
    context.make_current()
    return context


_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
)


class OffscreenRenderer:
    """Renders ``model`` into ``height`` x ``width`` RGB (uint8) or depth (float32, metres) images
    on :func:`shared_gl_context`, in the thread that made it.  :meth:`close` frees its render
    context (so does garbage collection, in the same thread)."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, max_geom: int = 10000):
        offwidth, offheight = int(model.vis.global_.offwidth), int(model.vis.global_.offheight)
        if width > offwidth or height > offheight:
            raise ValueError(
                f"image {width}x{height} is larger than the model's offscreen buffer "
                f"{offwidth}x{offheight} (model.vis.global_.offwidth/offheight)"
            )
        model.vis.quality.offsamples = 0
        self.model, self.height, self.width = model, int(height), int(width)
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._context = shared_gl_context()
        self._thread = threading.get_ident()
        self._mjr: mujoco.MjrContext | None = mujoco.MjrContext(
            model, mujoco.mjtFontScale.mjFONTSCALE_150
        )
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        self._mjr.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._depth = False

    def _make_current(self) -> mujoco.MjrContext:
        """This renderer's GL context current and its own offscreen framebuffer bound: renderers
        share the context, and ``mjr_render`` draws into whichever framebuffer is bound."""
        if self._mjr is None:
            raise RuntimeError("render called after close")
        if threading.get_ident() != self._thread:
            raise RuntimeError(
                "an OffscreenRenderer renders in the thread that made it (its GL context is "
                "current there); make one in this thread"
            )
        self._context.make_current()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._mjr)
        return self._mjr

    def enable_depth_rendering(self) -> None:
        self._depth = True

    def disable_depth_rendering(self) -> None:
        self._depth = False

    def update_scene(self, data: mujoco.MjData, camera: str | mujoco.MjvCamera) -> None:
        """The scene of the state in ``data`` (kinematics computed) seen by ``camera``: a free
        ``MjvCamera`` or the name of one of the model's cameras."""
        if isinstance(camera, str):
            cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                names = [self.model.camera(i).name for i in range(self.model.ncam)]
                raise ValueError(f"the model has no camera {camera!r}; its cameras: {names}")
            camera = mujoco.MjvCamera()
            camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            camera.fixedcamid = cam_id
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene
        )
        for flag in _OFF_FLAGS:
            self.scene.flags[flag] = 0

    def render(self) -> np.ndarray:
        """The last :meth:`update_scene`'s image: ``(H, W, 3)`` uint8, or with depth rendering on
        ``(H, W)`` float32 distances along the view axis in metres."""
        mjr = self._make_current()
        if not self._depth:
            rgb = np.empty((self.height, self.width, 3), np.uint8)
            mujoco.mjr_render(self._rect, self.scene, mjr)
            mujoco.mjr_readPixels(rgb, None, self._rect, mjr)
            return np.flipud(rgb).copy()
        saved = self.scene.flags.copy()
        try:  # segmented drawing gives the depth buffer more precision far away
            self.scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
            self.scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
            depth = np.empty((self.height, self.width), np.float32)
            mujoco.mjr_render(self._rect, self.scene, mjr)
            mujoco.mjr_readPixels(None, depth, self._rect, mjr)
        finally:
            np.copyto(self.scene.flags, saved)
        return np.flipud(self._metres(depth)).copy()

    def _metres(self, depth_buffer: np.ndarray) -> np.ndarray:
        """Reversed-Z depth-buffer values (``mjDEPTH_ZEROFAR``) as metres from the camera."""
        extent = self.model.stat.extent
        near = np.float32(self.model.vis.map.znear * extent)
        far = np.float32(self.model.vis.map.zfar * extent)
        z = depth_buffer.astype(np.float64)
        if self.scene.camera[0].orthographic:
            return (far - z * (far - near)).astype(np.float32)
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        return (d / (z + c)).astype(np.float32)

    def close(self) -> None:
        """Free the render context (its framebuffers, the model's meshes and textures) in the GL
        context it was made in; idempotent."""
        if self._mjr is not None:
            self._context.make_current()
            self._mjr.free()
            self._mjr = None

    def __del__(self) -> None:  # an unclosed renderer frees its GPU objects in its own context
        if getattr(self, "_mjr", None) is not None and threading.get_ident() == self._thread:
            self.close()


def render_frame(
    renderer: OffscreenRenderer, data: mujoco.MjData, camera: str | mujoco.MjvCamera
) -> np.ndarray:
    """One ``(H, W, 3)`` uint8 frame of ``camera`` in the state ``data``."""
    renderer.update_scene(data, camera)
    return renderer.render()
