"""How often the dataset cameras see the hand and the object, over a manifest's entries.

Runs each entry's retarget-only transfer (cheap: no PPO; the cameras are aimed
from the episode itself, so the pipeline does not matter for the geometry),
aims the configured cameras (``export.cameras``, default: two fixed views and
one wrist view) and projects with the same calibration the dataset records:

- fixed cameras: the fraction of frames in which the object's origin and every
  fingertip project inside the image (target >= 99 %);
- the wrist camera: the fraction of the frames in which the object is held
  (the judge's "held") that show the object's origin.

Examples::

    .venv/bin/python tools/bench_cameras.py manifests/tcdm40_retarget_only.yaml --rows out/cams_adroit.jsonl
    .venv/bin/python tools/bench_cameras.py manifests/tcdm40_retarget_only.yaml --hand allegro \\
        --rows out/cams_allegro.jsonl --limit 5

``--rows FILE`` appends each finished entry to FILE (JSON lines) and skips the
entries already there, so a long run can be resumed in parts.  Prints one line
per entry and a table of the medians and minima over entries, and the totals
over all frames.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
from entry_overrides import OverrideError, override_entry  # noqa: E402

from pkda_datagen import pipeline  # noqa: E402
from pkda_datagen.export.cameras import camera_pose_world, plan_views, project  # noqa: E402
from pkda_datagen.manifest import load_manifest  # noqa: E402
from pkda_datagen.metrics import held_mask  # noqa: E402


def _calibrations(scene, episode, cameras):
    """Calibrations from one rendered frame per camera (rendering the first frame only is enough)."""
    from pkda_datagen.export.cameras import render_cameras

    first = dataclasses.replace(episode, sim_qpos=np.asarray(episode.sim_qpos)[:1])
    views = plan_views(
        scene.model, scene.object_body, episode, cameras
    )  # aimed at the whole episode
    _, calib = render_cameras(scene.model, scene.object_body, first, cameras, views=views)
    return calib


def measure(entry) -> dict:
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    episode = pipeline.rollout_stage(entry, demo, proposal, scene)
    cameras = entry.settings.export.camera_list(entry.settings.sim)
    calib = _calibrations(scene, episode, cameras)
    S = episode.num_steps
    points = np.concatenate([episode.object_pos_world[:, None], episode.fingertips_world], axis=1)
    held = held_mask(episode)
    row = {
        "entry": entry.id,
        "hand": Path(entry.settings.hand).stem,
        "frames": S,
        "held_frames": int(held.sum()),
    }
    for cam in cameras:
        c = calib[cam.name]
        pos, rot = camera_pose_world(c, episode.wrist_pos_world, episode.wrist_quat_wxyz)
        if c.pose_frame == "world":
            pos, rot = np.broadcast_to(pos, (S, 3)), np.broadcast_to(rot, (S, 3, 3))
        _, inside = project(c, points, pos, rot)
        if cam.kind == "fixed":
            row[f"{cam.name}_all_in_view"] = int(inside.all(axis=1).sum())
        else:
            row[f"{cam.name}_object_when_held"] = int((inside[:, 0] & held).sum())
    return row


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("manifest")
    parser.add_argument("--hand", default="", help="override every entry's hand")
    parser.add_argument("--limit", type=int, default=0)
    parser.add_argument(
        "--rows", default="", help="JSON-lines file: append finished entries, skip those there"
    )
    args = parser.parse_args(argv)
    manifest = load_manifest(args.manifest)
    entries = manifest.entries[: args.limit or None]
    rows_path = Path(args.rows) if args.rows else None
    done = {}
    if rows_path and rows_path.is_file():
        for line in rows_path.read_text().splitlines():
            r = json.loads(line)
            done[(r["entry"], r["hand"])] = r
    rows = []
    for entry in entries:
        try:
            entry = override_entry(entry, hand=args.hand)
        except OverrideError as exc:
            print(f"bench_cameras: {exc}", file=sys.stderr)
            return 2
        key = (entry.id, Path(entry.settings.hand).stem)
        if key in done:
            row = done[key]
        else:
            start = time.perf_counter()
            row = measure(entry)
            row["seconds"] = time.perf_counter() - start
            if rows_path:
                rows_path.parent.mkdir(parents=True, exist_ok=True)
                with open(rows_path, "a") as f:
                    f.write(json.dumps(row) + "\n")
        rows.append(row)
        shares = {
            k: row[k] / (row["held_frames"] if k.endswith("_when_held") else row["frames"])
            for k in row
            if k.endswith(("_in_view", "_when_held"))
            and (row["held_frames"] or not k.endswith("_when_held"))
        }
        print(
            f"{row['entry']:<24} {row['hand']:<8} frames {row['frames']:4d} held {row['held_frames']:4d}  "
            + "  ".join(f"{k} {100 * v:5.1f}%" for k, v in shares.items()),
            flush=True,
        )
    if not rows:
        return 0
    keys = [k for k in rows[0] if k.endswith(("_in_view", "_when_held"))]
    print(
        f"\n{'camera metric':<28} {'all frames':>10} {'median entry':>13} {'worst entry':>12}  over {len(rows)} entries"
    )
    for k in keys:
        base = "held_frames" if k.endswith("_when_held") else "frames"
        total = sum(r[k] for r in rows) / max(1, sum(r[base] for r in rows))
        per = [r[k] / r[base] for r in rows if r[base]]
        print(
            f"{k:<28} {100 * total:9.2f}% {100 * statistics.median(per):12.1f}% {100 * min(per):11.1f}%"
            if per
            else f"{k:<28} {'-':>10}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
