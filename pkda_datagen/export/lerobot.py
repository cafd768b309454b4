"""Success-gated LeRobot v3 dataset writer.

Writing goes through LeRobot's own API only
(``LeRobotDataset.create / add_frame / save_episode / finalize``); no parquet or
video file is written by hand. One :class:`LeRobotEpisodeWriter` owns one
dataset root; each simulated :class:`~pkda_datagen.records.Episode` becomes one
LeRobot episode.

Features: :mod:`pkda_datagen.export.features` (what each column holds, and its ``names``).

Sidecars (``depth/`` at the root, the others under ``<root>/meta/``):

- ``info.json`` gains a ``"license"`` key (the HF dataset-card spelling) and a
  ``"pkda"`` block with the licence and the writer's version tag. LeRobot
  rewrites ``info.json`` from its in-memory copy at every ``save_episode()``, so
  the keys are put in that copy and survive ``finalize()``.
- ``depth/episode_<index>.npz`` (a camera with ``depth: true``): per camera ``(S, H, W)``
  float16 depth in metres; LeRobot 0.4.4 stores only 8-bit colour, so depth lives beside
  the dataset, named in the episode's sidecar line and described in ``info.json``
  (``pkda.depth``).
- ``pkda_episodes.jsonl``: one JSON line per saved episode with ``entry_id``,
  ``episode_index``, the Verdict as a dict, ``success`` and ``licence``. NaN and
  infinite floats are written as ``null`` so the file is strict JSON.

Choices the paper leaves open:

- Frame timestamps are ``frame_index / fps`` (LeRobot's default); the Episode's
  ``control_rate_hz`` must equal ``fps`` (checked).
- An episode that fails while its frames are being added is discarded (its
  temporary frame images deleted) and the error re-raised as ExportError; the
  episodes saved before it stay in the dataset and ``finalize()`` still makes it
  loadable.
- Opening an existing non-empty root for appending is not supported yet and
  raises ExportError.
"""

from __future__ import annotations

import json
import logging
import math
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from pkda_datagen.artifacts import json_safe
from pkda_datagen.errors import ExportError
from pkda_datagen.export.features import (
    ACTION_KEY,
    ENV_KEY,
    STATE_KEY,
    contact_state,
    dataset_features,
    environment_state,
    index_by_name,
    require_finite,
    require_shapes,
)
from pkda_datagen.export.videos import IMAGE_PREFIX, PreparedVideos, ReplayEncoder, encode_videos
from pkda_datagen.records import Episode, Verdict

logger = logging.getLogger(__name__)

EPISODES_SIDECAR = "meta/pkda_episodes.jsonl"
DEPTH_DIR = "depth"


def _quiet_libraries() -> None:
    """Silence per-episode chatter of the libraries LeRobot drives (our own progress bar is enough)."""
    import warnings

    import datasets

    datasets.disable_progress_bars()
    warnings.filterwarnings(
        "ignore", message="Converting input from bool to", category=RuntimeWarning
    )
    import av.logging  # PyAV: LeRobot's video backend, and ours (export.videos)

    av.logging.set_level(av.logging.ERROR)
    # LeRobot puts libav's own stderr logger back after each video operation
    # (restore_default_callback), which prints an INFO line ("moving the moov atom") per
    # appended episode: libav's own threshold keeps warnings and errors only
    av.logging.set_libav_level(av.logging.WARNING)


class LeRobotEpisodeWriter:
    """Write Episodes into a new LeRobot v3 dataset at ``root``.

    Use as a context manager (``finalize()`` runs on normal exit and when an
    exception leaves the block) or call :meth:`finalize` yourself; it is
    idempotent.

    ``camera_names`` is either a sequence of names that all share
    ``image_shape`` ``(H, W, 3)``, or a mapping name -> ``(H, W, 3)``. Empty
    means no image feature. ``vcodec`` is passed to LeRobot (``libsvtav1`` is its
    default and decodes with every LeRobot backend).
    """

    def __init__(
        self,
        root: str | Path,
        repo_id: str,
        fps: int,
        robot_type: str,
        joint_names: Sequence[str],
        actuator_names: Sequence[str],
        camera_names: Sequence[str] | Mapping[str, Sequence[int]] = (),
        licence: str = "",
        use_videos: bool = True,
        finger_names: Sequence[str] = (),
        time_in_environment_state: bool = False,
        *,
        image_shape: Sequence[int] | None = None,
        vcodec: str = "libsvtav1",
        image_writer_threads: int = 4,
    ) -> None:
        self.root = Path(root)
        self.repo_id = repo_id
        self.fps = int(fps)
        self.robot_type = robot_type
        self.joint_names = [str(n) for n in joint_names]
        self.actuator_names = [str(n) for n in actuator_names]
        self.licence = licence
        self.use_videos = use_videos
        self.finger_names = [str(n) for n in finger_names]
        self.time_in_environment_state = bool(time_in_environment_state)
        self.cameras = self._camera_shapes(camera_names, image_shape)
        self._finalized = False
        self._num_saved = 0

        if self.fps <= 0 or self.fps != fps:
            raise ExportError(f"dataset {repo_id}: 'fps' must be a positive integer, got {fps!r}")
        for what, names in (
            ("joint_names", self.joint_names),
            ("actuator_names", self.actuator_names),
        ):
            if not names:
                raise ExportError(f"dataset {repo_id}: '{what}' must not be empty")
            if len(set(names)) != len(names):
                raise ExportError(f"dataset {repo_id}: '{what}' holds duplicate names {names}")
        if self.root.exists():
            if not self.root.is_dir() or any(self.root.iterdir()):
                raise ExportError(
                    f"dataset root {self.root} already exists and is not empty; appending to an "
                    "existing dataset is not supported yet: choose a new or empty output folder"
                )
            self.root.rmdir()  # LeRobot creates the root itself and refuses an existing one

        # Imported here so that importing pkda_datagen.export stays cheap.
        from lerobot.datasets.lerobot_dataset import LeRobotDataset
        from lerobot.datasets.utils import write_info

        _quiet_libraries()

        self._write_info = write_info
        try:
            self.dataset = LeRobotDataset.create(
                repo_id=repo_id,
                fps=self.fps,
                features=self.features(),
                root=self.root,
                robot_type=robot_type,
                use_videos=use_videos,
                image_writer_threads=image_writer_threads if self.cameras and not use_videos else 0,
                vcodec=vcodec,
            )
        except (ValueError, OSError) as exc:
            raise ExportError(
                f"dataset {repo_id} at {self.root}: LeRobot refused to create it: {exc}"
            ) from exc
        # Videos arrive encoded (export.videos: rendered and encoded in the worker, or here by add_episode),
        # through LeRobot's streaming-encoder interface; no frame image is written.
        self._replay: ReplayEncoder | None = None
        if self.cameras and use_videos:
            self._replay = ReplayEncoder()
            self.dataset._streaming_encoder = self._replay
        info = self.dataset.meta.info
        info["license"] = licence
        info["pkda"] = {
            "licence": licence,
            "episodes_sidecar": EPISODES_SIDECAR,
            "writer": "pkda-datagen",
        }
        write_info(info, self.root)
        self.sidecar_path = self.root / EPISODES_SIDECAR

    # ------------------------------------------------------------------ features
    @staticmethod
    def _camera_shapes(
        camera_names: Sequence[str] | Mapping[str, Sequence[int]], image_shape: Sequence[int] | None
    ) -> dict[str, tuple[int, int, int]]:
        if isinstance(camera_names, Mapping):
            shapes = {str(k): tuple(int(s) for s in v) for k, v in camera_names.items()}
        else:
            names = [str(n) for n in camera_names]
            if names and image_shape is None:
                raise ExportError(f"cameras {names} need 'image_shape' (H, W, 3)")
            shapes = {n: tuple(int(s) for s in image_shape) for n in names}  # type: ignore[union-attr]
        for name, shape in shapes.items():
            if len(shape) != 3 or shape[2] != 3 or min(shape) <= 0:
                raise ExportError(f"camera '{name}': image shape must be (H, W, 3), got {shape}")
            if "/" in name or not name:
                raise ExportError(f"camera name {name!r} must be non-empty and contain no '/'")
        return cast(dict[str, tuple[int, int, int]], shapes)  # every shape checked (H, W, 3) above

    def features(self) -> dict[str, dict]:
        """The LeRobot feature dictionary this writer declares."""
        return dataset_features(
            self.joint_names,
            self.actuator_names,
            self.finger_names,
            self.cameras,
            self.use_videos,
            self.time_in_environment_state,
        )

    # ------------------------------------------------------------------ writing
    @property
    def num_episodes(self) -> int:
        return self._num_saved

    def _check_episode(
        self, episode: Episode, entry_id: str, videos: PreparedVideos | None = None
    ) -> None:
        S = episode.num_steps
        if S < 1:
            raise ExportError(f"entry '{entry_id}': episode has no steps")
        if not math.isclose(float(episode.control_rate_hz), self.fps, rel_tol=1e-6):
            raise ExportError(
                f"entry '{entry_id}': episode control rate {episode.control_rate_hz} Hz differs from "
                f"the dataset fps {self.fps}"
            )
        shapes = {
            "qpos": (episode.qpos, (S, len(episode.joint_names))),
            "ctrl": (episode.ctrl, (S, len(episode.actuator_names))),
            "object_pos_world": (episode.object_pos_world, (S, 3)),
            "object_quat_wxyz": (episode.object_quat_wxyz, (S, 4)),
        }
        require_shapes(shapes, entry_id)
        for cam, shape in self.cameras.items():
            if videos is not None:
                v = videos.videos.get(cam)
                if v is None:
                    raise ExportError(
                        f"entry '{entry_id}': no prepared video for camera '{cam}'; "
                        f"it has {sorted(videos.videos)}"
                    )
                if v.shape != shape or v.num_frames != S:
                    raise ExportError(
                        f"entry '{entry_id}': camera '{cam}' video is {v.num_frames} frames of "
                        f"{v.shape}, expected {S} of {shape}"
                    )
                continue
            frames = episode.images.get(cam)
            if frames is None:
                raise ExportError(
                    f"entry '{entry_id}': episode has no frames for camera '{cam}'; it has {sorted(episode.images)}"
                )
            if frames.shape != (S, *shape) or frames.dtype != np.uint8:
                raise ExportError(
                    f"entry '{entry_id}': camera '{cam}' frames are {frames.dtype}{frames.shape}, "
                    f"expected uint8{(S, *shape)}"
                )

    def add_episode(
        self,
        episode: Episode,
        verdict: Verdict,
        task: str,
        entry_id: str,
        success: bool,
        cameras: dict | None = None,
        videos: PreparedVideos | None = None,
        variant: dict | None = None,
    ) -> int:
        """Write every step of ``episode`` as one LeRobot episode; return its index.

        ``videos``: the cameras' encoded videos (:mod:`pkda_datagen.export.videos`, made in the
        worker); without them, ``episode.images`` are encoded here, the same way.

        ``cameras``: each camera's calibration for this episode
        (:class:`~pkda_datagen.export.cameras.CameraCalibration` as a dict), recorded in the
        episode's sidecar line (``cameras``); the first episode's intrinsics also go into
        ``meta/info.json`` (``pkda.cameras``).

        ``variant``: a variant episode's parameters
        (:meth:`~pkda_datagen.variants.settings.VariantParams.to_dict`), recorded in its sidecar line.

        ``success`` is the caller's overall PKDA success flag (``pkda_success``
        column); ``verdict.tsr_success`` and ``verdict.dtw_distance`` fill their
        own columns. Gating is the caller's job (see :func:`~pkda_datagen.export.gate.should_export`).
        """
        if self._finalized:
            raise ExportError(
                f"dataset {self.repo_id} at {self.root} is finalized; cannot add entry '{entry_id}'"
            )
        if not isinstance(task, str) or not task:
            raise ExportError(
                f"entry '{entry_id}': 'task' must be a non-empty string, got {task!r}"
            )
        if self._replay is not None and videos is None:
            self._check_episode(episode, entry_id)  # the frames, as without prepared videos
            videos = encode_videos({c: episode.images[c] for c in self.cameras}, self.fps, cameras)
        self._check_episode(episode, entry_id, videos if self._replay is not None else None)
        jidx = index_by_name(episode.joint_names, self.joint_names, "joints", entry_id)
        aidx = index_by_name(episode.actuator_names, self.actuator_names, "actuators", entry_id)

        state = np.asarray(episode.qpos, dtype=np.float64)[:, jidx].astype(np.float32)
        action = np.asarray(episode.ctrl, dtype=np.float64)[:, aidx].astype(np.float32)
        env = environment_state(
            np.asarray(episode.object_pos_world),
            np.asarray(episode.object_quat_wxyz),
            np.arange(episode.num_steps) / self.fps if self.time_in_environment_state else None,
        )
        require_finite({"qpos": state, "ctrl": action, "object pose": env}, entry_id)
        extra = contact_state(episode, self.finger_names, entry_id) if self.finger_names else {}
        tsr = np.array([bool(verdict.tsr_success)], dtype=bool)
        dtw = np.array([verdict.dtw_distance], dtype=np.float32)
        ok = np.array([bool(success)], dtype=bool)

        ds = self.dataset
        episode_index = int(ds.meta.total_episodes)
        placeholders = {cam: np.zeros(shape, dtype=np.uint8) for cam, shape in self.cameras.items()}
        if self._replay is not None and videos is not None:
            self._replay.load(videos)
        try:
            for t in range(episode.num_steps):
                frame: dict[str, Any] = {
                    STATE_KEY: state[t],
                    ACTION_KEY: action[t],
                    ENV_KEY: env[t],
                    "tsr_success": tsr.copy(),
                    "dtw_distance": dtw.copy(),
                    "pkda_success": ok.copy(),
                    "task": task,
                }
                for key, values in extra.items():
                    frame[key] = values[t]
                for (
                    cam
                ) in self.cameras:  # the pixels travel in the prepared videos when there are any
                    frame[IMAGE_PREFIX + cam] = (
                        placeholders[cam] if self._replay is not None else episode.images[cam][t]
                    )
                ds.add_frame(frame)
        except Exception as exc:
            self._discard_buffer(episode_index)
            raise ExportError(
                f"entry '{entry_id}': adding frames to dataset {self.repo_id} failed: {exc}"
            ) from exc
        try:
            ds.save_episode()
        except Exception as exc:
            self._discard_buffer(episode_index)
            raise ExportError(
                f"entry '{entry_id}': saving episode {episode_index} of {self.repo_id} failed: {exc}"
            ) from exc

        record = {
            "entry_id": entry_id,
            "episode_index": episode_index,
            "task": task,
            "num_frames": episode.num_steps,
            "verdict": verdict.to_dict(),
            "success": bool(success),
            "licence": self.licence,
            "cameras": cameras or {},
        }
        if variant is not None:  # the drawn parameters of a variant episode (pkda_datagen.variants)
            record["variant"] = variant
        depth = (
            {}
            if videos is None
            else {c: v.depth_m for c, v in videos.videos.items() if v.depth_m is not None}
        )
        if depth:
            record["depth"] = self._write_depth(episode_index, depth)
        if cameras and "cameras" not in self.dataset.meta.info["pkda"]:
            info = self.dataset.meta.info
            info["pkda"]["cameras"] = {
                name: {
                    k: c[k]
                    for k in ("kind", "width", "height", "fx", "fy", "cx", "cy", "pose_frame")
                }
                for name, c in cameras.items()
            }
            self._write_info(info, self.root)
        with open(self.sidecar_path, "a", encoding="utf-8") as f:
            f.write(json.dumps(json_safe(record), allow_nan=False) + "\n")
        self._num_saved += 1
        return episode_index

    def _write_depth(self, episode_index: int, depth: dict[str, np.ndarray]) -> str:
        """``depth/episode_<index>.npz`` beside the dataset's data: per camera ``(S, H, W)`` float16
        metres; its path (relative to the root) goes into the episode's sidecar line and ``info.json``
        says how to read it (``pkda.depth``)."""
        rel = f"{DEPTH_DIR}/episode_{episode_index:06d}.npz"
        path = self.root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".partial.npz")
        with open(tmp, "wb") as f:
            arrays: dict[str, np.ndarray] = {
                name: np.asarray(d, dtype=np.float16) for name, d in depth.items()
            }
            np.savez_compressed(f, allow_pickle=False, **arrays)
        tmp.replace(path)
        info = self.dataset.meta.info
        if "depth" not in info["pkda"]:
            info["pkda"]["depth"] = {
                "path": f"{DEPTH_DIR}/episode_{{episode_index:06d}}.npz",
                "cameras": sorted(depth),
                "layout": "one array per camera, (frames, height, width) float16, metres from the camera "
                "along its optical axis, the frames of the episode's video",
            }
            self._write_info(info, self.root)
        return rel

    def _discard_buffer(self, episode_index: int) -> None:
        """Drop a half-written episode: LeRobot's buffer and its temporary frame images."""
        ds = self.dataset
        if self._replay is not None:
            self._replay.cancel_episode()
        try:
            ds._wait_image_writer()
        except Exception as exc:  # the frames are deleted below either way; say why the wait failed
            logger.warning(
                "dataset %s: waiting for the image writer failed while discarding episode %d: %s",
                self.repo_id,
                episode_index,
                exc,
            )
        for cam in self.cameras:
            img_dir = self.root / "images" / (IMAGE_PREFIX + cam) / f"episode-{episode_index:06d}"
            shutil.rmtree(img_dir, ignore_errors=True)
        ds.episode_buffer = ds.create_episode_buffer()

    def finalize(self) -> None:
        """Close LeRobot's writers so the dataset is loadable; safe to call twice."""
        if self._finalized:
            return
        self._finalized = True
        ds = self.dataset
        try:
            ds.stop_image_writer()
        finally:
            ds.finalize()
        # LeRobot leaves empty per-camera folders of temporary PNGs behind.
        images = self.root / "images"
        if images.is_dir():
            for sub in sorted(images.rglob("*"), reverse=True):
                if sub.is_dir() and not any(sub.iterdir()):
                    sub.rmdir()
            if not any(images.iterdir()):
                images.rmdir()

    def abandon(self) -> None:
        """Stop writing and delete the dataset root: it is never finalised or published.

        Used after a failed write, when the caller rebuilds the dataset elsewhere.
        LeRobot's image writer threads are stopped and its parquet writers closed first:
        LeRobot flushes its buffered episode metadata when a dataset object is garbage
        collected, which would otherwise re-create the deleted folder at some later
        moment (seen as a stray ``<name>.partial`` next to the published dataset).
        """
        if not self._finalized:
            self._finalized = True
            for what, close in (
                ("stopping the image writer", self.dataset.stop_image_writer),
                ("closing the parquet writers", self.dataset.finalize),
            ):
                try:
                    close()
                except Exception as exc:  # the root is deleted next; nothing of it is kept
                    logger.warning(
                        "dataset %s: %s of an abandoned dataset failed: %s", self.repo_id, what, exc
                    )
        shutil.rmtree(self.root, ignore_errors=True)

    @property
    def finalized(self) -> bool:
        return self._finalized

    def __enter__(self) -> "LeRobotEpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.finalize()

    def __repr__(self) -> str:
        return (
            f"LeRobotEpisodeWriter(root={str(self.root)!r}, repo_id={self.repo_id!r}, fps={self.fps}, "
            f"episodes={self._num_saved}, finalized={self._finalized})"
        )
