"""An episode's camera videos, rendered and encoded where the episode was simulated.

Rendering and encoding are most of an export's cost (``tools/bench_runner.py``), so a
worker does them right after judging an exportable entry (:func:`prepare_videos`)
and hands the result to the driver as one more stage artifact (``work/<id>/videos.npz``,
keyed with the entry's export settings).  The driver then only appends the episode:
:class:`LeRobotEpisodeWriter` gives LeRobot the prepared files through
:class:`ReplayEncoder`, which speaks the interface of LeRobot's own
``StreamingVideoEncoder``, so ``save_episode`` moves or concatenates the video and
takes the encoder's statistics exactly as it does for a streamed recording.

Encoding is PyAV with LeRobot's default settings (``libsvtav1``, ``yuv420p``, GOP 2,
CRF 30), and the statistics are the ones LeRobot's streaming encoder reports: per
channel over every pixel (frames above 300 px downsampled as LeRobot does), min, max,
mean, std, the 1/10/50/90/99 % quantiles and the pixel count.  PyAV is used directly
rather than through ``lerobot.datasets.video_utils``, whose import alone takes about
4 s in a fresh worker process, longer than rendering a short episode.  The same frames
give the same bytes, so a dataset written by two workers is identical to one written
inline (``tests/test_runner.py``).
"""

from __future__ import annotations

import io
import json
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pkda_datagen.errors import ExportError

IMAGE_PREFIX = "observation.images."


@dataclass
class CameraVideo:
    """One camera's encoded episode: the mp4 file's bytes, LeRobot's encoder statistics of its
    frames (per channel, 0-255), the frame shape ``(H, W, 3)`` and count, and the calibration."""

    mp4: bytes
    stats: dict[str, np.ndarray]
    shape: tuple[int, int, int]
    num_frames: int
    calibration: dict = field(default_factory=dict)
    depth_m: np.ndarray | None = (
        None  # (S, H, W) float16, metres, when the camera's ``depth`` is set
    )


@dataclass
class PreparedVideos:
    """Every camera's :class:`CameraVideo` for one episode, by camera name."""

    videos: dict[str, CameraVideo]

    @property
    def calibrations(self) -> dict[str, dict]:
        return {name: v.calibration for name, v in self.videos.items()}

    def to_bytes(self) -> bytes:
        """One ``.npz``: ``<cam>.mp4`` (uint8) and ``<cam>.stats.<name>`` arrays, the rest as JSON ``meta``."""
        arrays: dict[str, np.ndarray] = {"meta": np.array("")}
        meta = {}
        for name, v in self.videos.items():
            arrays[f"{name}.mp4"] = np.frombuffer(v.mp4, dtype=np.uint8)
            for stat, value in v.stats.items():
                arrays[f"{name}.stats.{stat}"] = np.asarray(value)
            if v.depth_m is not None:
                arrays[f"{name}.depth_m"] = v.depth_m
            meta[name] = {
                "shape": list(v.shape),
                "num_frames": v.num_frames,
                "calibration": v.calibration,
                "stats": sorted(v.stats),
            }
        arrays["meta"] = np.array(json.dumps(meta))
        buf = io.BytesIO()
        np.savez(buf, allow_pickle=False, **arrays)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> PreparedVideos:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            videos = {
                name: CameraVideo(
                    mp4=z[f"{name}.mp4"].tobytes(),
                    stats={s: z[f"{name}.stats.{s}"] for s in m["stats"]},
                    shape=(int(m["shape"][0]), int(m["shape"][1]), int(m["shape"][2])),
                    num_frames=int(m["num_frames"]),
                    calibration=m["calibration"],
                    depth_m=z[f"{name}.depth_m"] if f"{name}.depth_m" in z.files else None,
                )
                for name, m in meta.items()
            }
        return cls(videos)


VCODEC = "libsvtav1"
CODEC_OPTIONS = {"g": "2", "crf": "30"}  # LeRobot 0.4's defaults for libsvtav1
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


def _downsampled(frame_hwc: np.ndarray) -> np.ndarray:
    """LeRobot's statistics downsampling: frames of 300 px or more keep every k-th pixel (~150 px)."""
    h, w = frame_hwc.shape[:2]
    if max(h, w) < 300:
        return frame_hwc
    k = int(w / 150) if w > h else int(h / 150)
    return frame_hwc[::k, ::k]


def frame_statistics(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel statistics of ``(S, H, W, 3)`` uint8 frames, in LeRobot's streaming-encoder form.

    Computed from each channel's 256-bin histogram, which gives the same minimum, maximum, mean
    and linearly interpolated quantiles as sorting every pixel (``numpy.quantile``), and the
    standard deviation to within rounding, twenty times faster (``tests/export/test_videos.py``)."""
    pixels = np.concatenate([_downsampled(f).reshape(-1, f.shape[-1]) for f in frames])
    n = int(pixels.shape[0])
    values = np.arange(256, dtype=np.float64)
    columns: dict[str, list[float]] = {k: [] for k in ("min", "max", "mean", "std")}
    quantiles: list[list[float]] = [[] for _ in QUANTILES]
    for c in range(pixels.shape[1]):
        counts = np.bincount(pixels[:, c], minlength=256)
        present = np.flatnonzero(counts)
        mean = float(counts @ values) / n
        columns["min"].append(float(present[0]))
        columns["max"].append(float(present[-1]))
        columns["mean"].append(mean)
        columns["std"].append(float(np.sqrt(float(counts @ (values - mean) ** 2) / n)))
        cumulative = np.cumsum(counts)
        for column, q in zip(quantiles, QUANTILES):
            position = q * (n - 1)  # numpy's "linear" method: between two neighbours in order
            below = int(np.floor(position))
            above = min(below + 1, n - 1)
            low = float(np.searchsorted(cumulative, below, side="right"))
            high = float(np.searchsorted(cumulative, above, side="right"))
            column.append(low + (high - low) * (position - below))
    stats = {k: np.array(v) for k, v in columns.items()}
    stats["count"] = np.array([n])
    for q, column in zip(QUANTILES, quantiles):
        stats[f"q{int(round(q * 100)):02d}"] = np.array(column)
    return stats


def encode_mp4(frames: np.ndarray, fps: int, vcodec: str = VCODEC) -> bytes:
    """``(S, H, W, 3)`` uint8 frames as the bytes of an mp4 (PyAV, LeRobot's settings)."""
    from fractions import Fraction

    import av
    from av.video.stream import VideoStream

    S, H, W, _ = frames.shape
    with tempfile.TemporaryDirectory(prefix="pkda_video_") as tmp:
        path = Path(tmp) / "episode.mp4"
        with av.open(str(path), "w") as container:
            stream = container.add_stream(vcodec, int(fps), options=dict(CODEC_OPTIONS))
            if not isinstance(stream, VideoStream):
                raise ExportError(f"codec {vcodec!r} did not give a video stream")
            stream.pix_fmt, stream.width, stream.height = "yuv420p", W, H
            stream.time_base = Fraction(1, int(fps))
            for t in range(S):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[t]), format="rgb24")
                frame.pts, frame.time_base = t, Fraction(1, int(fps))
                for packet in stream.encode(frame):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        return path.read_bytes()


def encode_videos(
    images: dict[str, np.ndarray],
    fps: int,
    calibrations: dict[str, dict] | None = None,
    vcodec: str = VCODEC,
) -> PreparedVideos:
    """Encode ``(S, H, W, 3)`` uint8 frames per camera (:func:`encode_mp4`, :func:`frame_statistics`)."""
    lengths = {name: len(frames) for name, frames in images.items()}
    if len(set(lengths.values())) > 1 or (lengths and min(lengths.values()) < 2):
        raise ExportError(f"camera frame counts differ or are below 2: {lengths}")
    videos = {}
    for name, frames in images.items():
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ExportError(
                f"camera '{name}': frames must be uint8 (S, H, W, 3), got {frames.dtype}{frames.shape}"
            )
        videos[name] = CameraVideo(
            mp4=encode_mp4(frames, fps, vcodec),
            stats=frame_statistics(frames),
            shape=(int(frames.shape[1]), int(frames.shape[2]), 3),
            num_frames=len(frames),
            calibration=(calibrations or {}).get(name, {}),
        )
    return PreparedVideos(videos)


def prepare_videos(scene, episode, cameras, fps: int) -> PreparedVideos:
    """Render every camera of ``episode`` in ``scene`` (:func:`~pkda_datagen.export.cameras.render_cameras`)
    and encode the frames (:func:`encode_videos`)."""
    from pkda_datagen.export.cameras import render_cameras

    depth: dict[str, np.ndarray] = {}
    images, calib = render_cameras(
        scene.model, scene.object_body, episode, cameras, depth_out=depth
    )
    videos = encode_videos(images, fps, {name: c.to_dict() for name, c in calib.items()})
    for name, d in depth.items():
        videos.videos[name].depth_m = d.astype(np.float16)
    return videos


class ReplayEncoder:
    """LeRobot's streaming-encoder interface, handing over videos encoded beforehand.

    :meth:`load` sets the next episode's videos; ``save_episode`` then receives each as a
    temporary file in its own folder under the dataset root (which LeRobot moves or
    concatenates into the chunk, then deletes) with its statistics.  Frames fed to it are
    ignored: they are placeholders, the pixels are in the prepared files.
    """

    def __init__(self) -> None:
        self._next: dict[str, CameraVideo] = {}
        self._paths: dict[str, Path] = {}

    def load(self, videos: PreparedVideos) -> None:
        self._next = {IMAGE_PREFIX + name: v for name, v in videos.videos.items()}

    def start_episode(self, video_keys: list[str], temp_dir: Path) -> None:
        missing = [k for k in video_keys if k not in self._next]
        if missing:
            raise ExportError(f"no prepared video for {missing}")
        self.cancel_episode()
        for key in video_keys:
            folder = Path(tempfile.mkdtemp(dir=temp_dir))
            path = folder / f"{key}_prepared.mp4"
            path.write_bytes(self._next[key].mp4)
            self._paths[key] = path

    def feed_frame(self, video_key: str, image: np.ndarray) -> None:
        if video_key not in self._paths:
            raise ExportError(f"no episode started for {video_key}")

    def finish_episode(self) -> dict[str, tuple[Path, dict | None]]:
        results: dict[str, tuple[Path, dict | None]] = {
            key: (path, dict(self._next[key].stats)) for key, path in self._paths.items()
        }
        self._paths = {}
        self._next = {}
        return results

    def cancel_episode(self) -> None:
        for path in self._paths.values():
            shutil.rmtree(path.parent, ignore_errors=True)
        self._paths = {}

    def close(self) -> None:
        self.cancel_episode()
