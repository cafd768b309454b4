"""Export time per episode with 1, 2 and 3 cameras: rendering, then LeRobot's save_episode (video encoding).

Uses the stored episode of one finished entry (its ``work/<id>/`` artifacts), so
no simulation runs.  Each camera count is exported ``--repeats`` times into a
fresh dataset; the table gives the median seconds of rendering and of writing
(``add_episode``, which encodes the videos), and the episode's length.

    .venv/bin/python tools/bench_export.py manifests/quickstart.yaml --entry mug_drink3 --repeats 3
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pkda_datagen import artifacts as art  # noqa: E402
from pkda_datagen import pipeline  # noqa: E402
from pkda_datagen.export.cameras import render_cameras  # noqa: E402
from pkda_datagen.export.lerobot import LeRobotEpisodeWriter  # noqa: E402
from pkda_datagen.manifest import load_manifest  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("manifest")
    parser.add_argument(
        "--entry", required=True, help="an entry of the manifest that has finished (work/<id>/)"
    )
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    manifest = load_manifest(args.manifest)
    entry = next((e for e in manifest.entries if e.id == args.entry), None)
    if entry is None:
        print(f"bench_export: no entry {args.entry!r} in {args.manifest}", file=sys.stderr)
        return 2
    store = art.EntryStore(manifest.output, entry.id)
    try:
        demo = art.demo_from_bytes(store.read("source"))
        episode = art.episode_from_bytes(store.read("transfer"))
        verdict = art.verdict_from_dict(__import__("json").loads(store.read("judge")))
    except (OSError, art.ArtifactCorrupt) as exc:
        print(f"bench_export: {exc}; run the manifest first", file=sys.stderr)
        return 2
    scene = pipeline.scene_for(entry, demo)
    cameras = entry.settings.export.camera_list(entry.settings.sim)
    print(
        f"{entry.id}: {episode.num_steps} steps at {episode.control_rate_hz:g} Hz; cameras "
        f"{[c.name for c in cameras]} at {cameras[0].width}x{cameras[0].height}"
    )
    print(
        f"{'cameras':>7} {'render s':>9} {'write s':>8} {'total s':>8}  (median of {args.repeats})"
    )
    for n in range(1, len(cameras) + 1):
        render_s, write_s = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            images, calib = render_cameras(scene.model, scene.object_body, episode, cameras[:n])
            t1 = time.perf_counter()
            episode.images = images
            with tempfile.TemporaryDirectory() as tmp:
                writer = LeRobotEpisodeWriter(
                    root=Path(tmp) / "ds",
                    repo_id="bench/export",
                    fps=int(round(episode.control_rate_hz)),
                    robot_type="bench",
                    joint_names=episode.joint_names,
                    actuator_names=episode.actuator_names,
                    camera_names={k: v.shape[1:] for k, v in images.items()},
                    finger_names=episode.finger_names,
                )
                writer.add_episode(
                    episode,
                    verdict,
                    "bench",
                    entry.id,
                    verdict.success,
                    cameras={k: c.to_dict() for k, c in calib.items()},
                )
                writer.finalize()
            t2 = time.perf_counter()
            render_s.append(t1 - t0)
            write_s.append(t2 - t1)
        r, w = statistics.median(render_s), statistics.median(write_s)
        print(f"{n:>7} {r:9.2f} {w:8.2f} {r + w:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
