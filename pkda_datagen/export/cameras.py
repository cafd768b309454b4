"""Dataset cameras: fixed views aimed at the episode's workspace, and a camera mounted on the wrist.

Configured by ``export.cameras`` (a list of :class:`CameraSettings`); the default
is two fixed views and one wrist view (:data:`DEFAULT_CAMERAS`).

- **Fixed** (``kind: fixed``): a MuJoCo free camera looking from ``azimuth_deg`` /
  ``elevation_deg`` at the centre of the episode's *workspace*, every object
  position and every fingertip (robot and human) over the whole episode, from
  the distance at which the workspace's bounding sphere, grown by the object's
  own radius and by ``margin``, fits the narrower field of view.  So the hand
  and the object stay in frame from the first to the last step, without aiming
  by hand for each task.  The view is fixed for an episode and differs between
  episodes.
- **Wrist** (``kind: wrist``): the model camera ``pkda_wrist`` on the wrist mount
  body (see :meth:`pkda_datagen.hands.HandSpec.wrist_camera_in_mount`): on the
  palmar side of the wrist, looking past the palm along the fingers, rolling
  with the hand.

:class:`CameraCalibration` is what the dataset metadata records per episode and
camera: pinhole intrinsics ``fx, fy, cx, cy`` (pixels) and, in OpenCV's camera
convention (x right, y down, z forward), the camera-to-world pose for a fixed
camera, or the camera-to-wrist-mount pose for a mounted one (its world pose is
``observation.ee_pose`` composed with it).  :func:`project` maps world points
to pixels with it; ``tools/bench_cameras.py`` uses it to measure how often the
hand and the object are in view.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pkda_datagen.offscreen import OffscreenRenderer, render_frame
from pkda_datagen.poses import quat_wxyz_to_mat
from pkda_datagen.scene import WRIST_CAMERA


class CameraSettings(BaseModel):
    """One dataset camera (an item of manifest ``export.cameras``)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(pattern=r"^[A-Za-z0-9_]+$")
    kind: Literal["fixed", "wrist"] = "fixed"
    width: int = Field(default=320, ge=16, le=4096)
    height: int = Field(default=240, ge=16, le=4096)
    fovy_deg: float = Field(default=50.0, gt=1, lt=179)
    azimuth_deg: float = Field(
        default=-60.0, ge=-360, le=360
    )  # fixed: where it looks from, about world z
    elevation_deg: float = Field(default=-25.0, ge=-89, le=89)  # fixed: negative looks down
    margin: float = Field(default=1.15, ge=1, le=5)  # fixed: workspace sphere grown by this
    #: Also write the camera's depth (metres along the optical axis, float16), one ``.npz`` per
    #: episode beside the dataset: LeRobot 0.4.4 stores only 8-bit colour videos and images.
    depth: bool = False


DEFAULT_CAMERAS: tuple[CameraSettings, ...] = (
    CameraSettings(name="front", azimuth_deg=-60.0, elevation_deg=-25.0),
    CameraSettings(name="side", azimuth_deg=30.0, elevation_deg=-35.0),
    CameraSettings(name="wrist", kind="wrist", fovy_deg=80.0),
)


@dataclass(frozen=True)
class FreeView:
    """A MuJoCo free camera: where it looks, from how far, from which direction (degrees)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth_deg: float
    elevation_deg: float


@dataclass
class CameraCalibration:
    """Intrinsics (pixels) and the OpenCV-convention pose of one camera in one episode."""

    name: str
    kind: str
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    pose_frame: str  # "world" (fixed) or "wrist_mount" (mounted)
    pos: list[float]  # camera origin in pose_frame
    rot: list[list[float]]  # columns: camera x (right), y (down), z (forward) in pose_frame

    def to_dict(self) -> dict:
        return asdict(self)


def aim_fixed(points_world: np.ndarray, object_radius_m: float, cam: CameraSettings) -> FreeView:
    """The free-camera view of ``cam`` that keeps every point (and the object around it) in frame."""
    pts: np.ndarray = np.asarray(points_world, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.size == 0:
        raise ValueError("no finite workspace point to aim the camera at")
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    radius = float(np.max(np.linalg.norm(pts - centre, axis=1))) + float(object_radius_m)
    half_fovy = math.radians(cam.fovy_deg) / 2.0
    half_fovx = math.atan(math.tan(half_fovy) * cam.width / cam.height)
    distance = cam.margin * max(radius, 0.05) / math.sin(min(half_fovy, half_fovx))
    lookat = (float(centre[0]), float(centre[1]), float(centre[2]))
    return FreeView(lookat, float(distance), cam.azimuth_deg, cam.elevation_deg)


def _mjv_camera(
    model: mujoco.MjModel, cam: CameraSettings, view: FreeView | None
) -> mujoco.MjvCamera:
    mjv = mujoco.MjvCamera()
    if cam.kind == "wrist":
        mjv.type = mujoco.mjtCamera.mjCAMERA_FIXED
        mjv.fixedcamid = model.camera(WRIST_CAMERA).id
    else:
        assert view is not None
        mjv.type = mujoco.mjtCamera.mjCAMERA_FREE
        mjv.lookat[:] = view.lookat
        mjv.distance = view.distance
        mjv.azimuth = view.azimuth_deg
        mjv.elevation = view.elevation_deg
    return mjv


def _calibration(
    cam: CameraSettings, gl: mujoco.MjvGLCamera, data: mujoco.MjData, model: mujoco.MjModel
) -> CameraCalibration:
    """Intrinsics and pose from the OpenGL camera MuJoCo rendered with (so they match the pixels)."""
    forward = np.asarray(gl.forward, float)
    up = np.asarray(gl.up, float)
    right = np.cross(forward, up)
    rot_world = np.stack([right, -up, forward], axis=1)  # OpenCV: x right, y down, z forward
    pos_world = np.asarray(gl.pos, float)
    height = gl.frustum_top - gl.frustum_bottom
    fy = cam.height * gl.frustum_near / height
    fx = fy  # square pixels: MuJoCo widens the frustum to the image's aspect
    cx = cam.width / 2.0 - gl.frustum_center * fx / gl.frustum_near
    cy = cam.height / 2.0 + 0.5 * (gl.frustum_top + gl.frustum_bottom) * fy / gl.frustum_near
    if cam.kind == "wrist":
        b = model.cam_bodyid[model.camera(WRIST_CAMERA).id]
        body_rot = data.xmat[b].reshape(3, 3)
        pos, rot, frame = (
            body_rot.T @ (pos_world - data.xpos[b]),
            body_rot.T @ rot_world,
            "wrist_mount",
        )
    else:
        pos, rot, frame = pos_world, rot_world, "world"
    return CameraCalibration(
        name=cam.name,
        kind=cam.kind,
        width=cam.width,
        height=cam.height,
        fx=float(fx),
        fy=float(fy),
        cx=float(cx),
        cy=float(cy),
        pose_frame=frame,
        pos=[float(v) for v in pos],
        rot=rot.tolist(),
    )


def camera_pose_world(
    calib: CameraCalibration,
    wrist_pos_world: np.ndarray | None = None,
    wrist_quat_wxyz: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The camera's world position (..., 3) and OpenCV rotation (..., 3, 3) (mounted: per wrist pose)."""
    pos, rot = np.asarray(calib.pos, float), np.asarray(calib.rot, float)
    if calib.pose_frame == "world":
        return pos, rot
    if wrist_pos_world is None or wrist_quat_wxyz is None:
        raise ValueError(
            f"camera {calib.name} is mounted on the wrist: its world pose needs the wrist pose"
        )
    wrist_rot = quat_wxyz_to_mat(wrist_quat_wxyz)
    return np.asarray(wrist_pos_world) + wrist_rot @ pos, wrist_rot @ rot


def project(
    calib: CameraCalibration,
    points_world: np.ndarray,
    cam_pos_world: np.ndarray,
    cam_rot_world: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``(..., P, 2)`` of world points ``(..., P, 3)`` and whether each lies inside the image, in front.

    ``cam_pos_world (..., 3)`` / ``cam_rot_world (..., 3, 3)`` from :func:`camera_pose_world`.
    """
    rel = np.asarray(points_world, float) - np.asarray(cam_pos_world)[..., None, :]
    local = np.einsum("...ji,...pj->...pi", np.asarray(cam_rot_world), rel)
    z = local[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = calib.fx * local[..., 0] / z + calib.cx
        v = calib.fy * local[..., 1] / z + calib.cy
    inside = (z > 1e-3) & (u >= 0) & (u < calib.width) & (v >= 0) & (v < calib.height)
    return np.stack([u, v], axis=-1), inside


def workspace_points(episode) -> np.ndarray:
    """Every position a fixed camera must keep in view: object (simulated and reference) and fingertips."""
    parts = [
        episode.object_pos_world,
        episode.ref_object_pos_world,
        np.asarray(episode.fingertips_world).reshape(-1, 3),
        np.asarray(episode.human_fingertips_world).reshape(-1, 3),
    ]
    return np.concatenate([np.asarray(p, float).reshape(-1, 3) for p in parts])


def object_radius_m(model: mujoco.MjModel, object_body: int) -> float:
    """Radius of a sphere about the object's frame origin that holds all its collision geoms."""
    geoms = [
        g
        for g in range(model.ngeom)
        if model.geom_bodyid[g] == object_body and model.geom_contype[g]
    ]
    if not geoms:
        return 0.05
    return float(max(np.linalg.norm(model.geom_pos[g]) + model.geom_rbound[g] for g in geoms))


def _aimed_views(
    points_world: np.ndarray, radius_m: float, cameras: tuple[CameraSettings, ...] | list
) -> dict[str, FreeView | None]:
    return {
        c.name: aim_fixed(points_world, radius_m, c) if c.kind == "fixed" else None for c in cameras
    }


def plan_views(
    model: mujoco.MjModel, object_body: int, episode, cameras: tuple[CameraSettings, ...] | list
) -> dict[str, FreeView | None]:
    """The view of every camera for one episode (None for mounted cameras)."""
    return _aimed_views(workspace_points(episode), object_radius_m(model, object_body), cameras)


class CameraRig:
    """Renders the cameras of ``cameras`` in a simulation state, one frame at a time: the fixed
    ones from their ``views`` (:func:`aim_fixed`), the wrist one from the mount.  Used for a whole
    recorded episode (:func:`render_cameras`) and for the gymnasium environment's live ``pixels``
    (:meth:`aimed_at`).  Cameras of one size share one renderer; :meth:`close` frees them."""

    def __init__(
        self,
        model: mujoco.MjModel,
        cameras: tuple[CameraSettings, ...] | list,
        views: dict[str, FreeView | None],
    ) -> None:
        self.model, self.cameras = model, tuple(cameras)
        model.vis.quality.offsamples = 0
        model.vis.global_.offwidth = max(
            int(model.vis.global_.offwidth), *(c.width for c in cameras)
        )
        model.vis.global_.offheight = max(
            int(model.vis.global_.offheight), *(c.height for c in cameras)
        )
        self.mjv = {c.name: _mjv_camera(model, c, views.get(c.name)) for c in self.cameras}
        self.renderers: dict[tuple[int, int], OffscreenRenderer] = {}

    @classmethod
    def aimed_at(
        cls,
        model: mujoco.MjModel,
        object_body: int,
        cameras: tuple[CameraSettings, ...] | list,
        points_world: np.ndarray,
    ) -> CameraRig:
        """A rig whose fixed cameras keep ``points_world`` (and the object around them) in frame."""
        return cls(
            model, cameras, _aimed_views(points_world, object_radius_m(model, object_body), cameras)
        )

    def _renderer(self, cam: CameraSettings) -> OffscreenRenderer:
        size = (cam.height, cam.width)
        if size not in self.renderers:
            self.renderers[size] = OffscreenRenderer(self.model, cam.height, cam.width)
        return self.renderers[size]

    def render_view(
        self, cam: CameraSettings, data: mujoco.MjData, with_depth: bool = False
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The ``(H, W, 3)`` uint8 frame of ``cam`` in the state ``data`` (kinematics and camera
        poses computed), and with ``with_depth`` its ``(H, W)`` float32 depth (metres, MuJoCo's
        linearised depth buffer) from the same view."""
        model = self.model
        saved_fovy = float(model.vis.global_.fovy)
        try:
            if cam.kind == "wrist":
                model.cam_fovy[model.camera(WRIST_CAMERA).id] = cam.fovy_deg
            else:
                model.vis.global_.fovy = cam.fovy_deg
            renderer = self._renderer(cam)
            frame = render_frame(renderer, data, self.mjv[cam.name])
            depth = None
            if with_depth:
                renderer.enable_depth_rendering()
                try:
                    depth = renderer.render()  # the scene render_frame updated
                finally:
                    renderer.disable_depth_rendering()
        finally:
            model.vis.global_.fovy = saved_fovy
        return frame, depth

    def calibration(self, cam: CameraSettings, data: mujoco.MjData) -> CameraCalibration:
        """The calibration of the frame of ``cam`` rendered last (call it before another camera of
        the same size renders): the camera MuJoCo rendered with, still in the renderer's scene."""
        return _calibration(cam, self._renderer(cam).scene.camera[0], data, self.model)

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """An ``(H, W, 3)`` uint8 frame per camera of the state in ``data`` (kinematics computed)."""
        return {cam.name: self.render_view(cam, data)[0] for cam in self.cameras}

    def close(self) -> None:
        for renderer in self.renderers.values():
            renderer.close()
        self.renderers.clear()


def render_cameras(
    model: mujoco.MjModel,
    object_body: int,
    episode,
    cameras: tuple[CameraSettings, ...] | list,
    views: dict[str, FreeView | None] | None = None,
    depth_out: dict[str, np.ndarray] | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, CameraCalibration]]:
    """``(S, H, W, 3)`` uint8 frames and the calibration of every camera, rendered from ``sim_qpos``.

    ``views``: the fixed cameras' views (default: :func:`plan_views` of ``episode``).
    ``depth_out``: when given, receives the ``(S, H, W)`` float32 depth (metres, MuJoCo's
    linearised depth buffer) of every camera whose ``depth`` is set, from the same view.

    Headless via ``MUJOCO_GL=egl``; shadows, reflections, skybox and multisampling
    are off (the difference between ~20 and ~1400 frames per second on a CPU).  Cameras
    of one size share one renderer: making a renderer (its GL context and the model's
    meshes uploaded) costs about 0.5 s here, more than rendering a short episode.
    """
    data = mujoco.MjData(model)
    views = views if views is not None else plan_views(model, object_body, episode, cameras)
    sim_qpos = np.asarray(episode.sim_qpos)
    images: dict[str, np.ndarray] = {}
    calibrations: dict[str, CameraCalibration] = {}
    rig = CameraRig(model, cameras, views)
    try:
        for cam in cameras:
            frames = np.zeros((len(sim_qpos), cam.height, cam.width, 3), dtype=np.uint8)
            depth = None
            if cam.depth and depth_out is not None:
                depth = depth_out[cam.name] = np.zeros(
                    (len(sim_qpos), cam.height, cam.width), np.float32
                )
            for i, qpos in enumerate(sim_qpos):
                data.qpos[:] = qpos
                mujoco.mj_kinematics(model, data)
                mujoco.mj_camlight(model, data)
                frames[i], frame_depth = rig.render_view(cam, data, depth is not None)
                if depth is not None:
                    depth[i] = frame_depth
                if i == 0:
                    calibrations[cam.name] = rig.calibration(cam, data)
            images[cam.name] = frames
    finally:
        rig.close()
    return images, calibrations
