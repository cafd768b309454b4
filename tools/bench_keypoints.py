"""Keypoints benchmark: GRAB/MyoDM demos as noisy camera-frame keypoints vs the clean source.

    HF_HUB_OFFLINE=1 MENAGERIE_ROOT=/work/shared/menagerie MUJOCO_GL=egl .venv/bin/python \\
        tools/bench_keypoints.py manifests/tcdm40_retarget_only.yaml --rows kp_rows.jsonl
    (options: --tasks a,b --limit 10 --seed 0 --jitter-m 0.02 --spike-deg 30 --spike-every 6
    --cutoff-hz HZ --work DIR; the manifest is optional, that one is the default;
    manifests/tcdm40_pkda.yaml judges the variants with the full PKDA transfer, minutes per task)

Each of the first ``--limit`` (10) manifest entries (grab-myodm, Adroit, the manifest's
pipeline and settings, the same for every task) runs three variants
through ``pipeline`` source -> propose -> scene -> transfer -> judge:

- ``clean``: the entry's grab-myodm Demonstration (``pipeline.source_stage``);
- ``kp``: it re-expressed as 21 MediaPipe-order keypoints and object poses in a camera
  frame, read back by the ``keypoints`` source (conditioning on, default settings);
- ``kp_noisy``: those tracks plus tracker-like noise, seeded by ``--seed`` and the task:
  Gaussian jitter per frame and axis on every keypoint and the object position, sigma
  ``jitter_m / 3`` (the "2 cm jitter" of tests/sources/test_keypoints.py), and
  ``--spike-deg`` object rotations about random axes on 1 in ``--spike-every`` (6) frames
  (at least one, >= 4 apart) of the rest before ``moving_mask`` of the clean demo.

Keypoint 0 = wrist, the tips = fingertips, the thumb CMC and MCPs at a fixed canonical
layout in the palm frame (index and ring MCP mirrored about the distal axis, so the
source's palm frame is exactly the demo's), the two middle joints of each finger at 40 %
and 70 % from it to the tip.  A fixed camera pose maps table -> camera; the entries give
it as ``camera_to_table`` (not estimated), are written as a YAML manifest per task and
loaded with ``load_manifest``.  The mesh is the demo's visual mesh; the keypoints source
has no collision hulls, so its scene uses CoACD's where grab-myodm uses MyoDM's own: the
``kp`` row shows what that (and the conditioning of clean tracks) changes alone.

Printed per task and variant: ``demonstration_quality`` (moving frames, the fraction of
them with thumb + another finger / >= 3 tips within 2 cm of the surface, the median
signed tip-to-surface cm per finger), the verdict (SR Grasp, SR Follow, Ep, Er, TSR,
``Verdict.success``), the mean distance from the clean demo (tips mm, palm deg, object
mm, deg; a task line gives it for the noise-free read-back: the sanity check); then the
totals and how many tasks' verdicts agree.  Ep/Er/TSR of a keypoint variant compare the
robot with that variant's own conditioned object track.  ``--rows FILE`` appends one
JSON line per task and skips the tasks already in it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import zlib
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import coacd  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from pkda_datagen import pipeline  # noqa: E402
from pkda_datagen.demo import Demonstration  # noqa: E402
from pkda_datagen.errors import PkdaError  # noqa: E402
from pkda_datagen.manifest import Entry, load_manifest  # noqa: E402
from pkda_datagen.metrics import summarise  # noqa: E402
from pkda_datagen.palm import palm_frame  # noqa: E402
from pkda_datagen.records import Verdict  # noqa: E402
from pkda_datagen.sources import demonstration_quality  # noqa: E402
from pkda_datagen.sources.common import TIPS_21
from pkda_datagen.sources.mano import INDEX_MCP_21, RING_MCP_21, WRIST_21  # noqa: E402
from pkda_datagen.sources.quality import moving_mask  # noqa: E402
from pkda_datagen.sources.table_frame import RigidTransform

VARIANTS = ("clean", "kp", "kp_noisy")
QUALITY_KEYS = ("num_moving", "frac_thumb_plus_one", "frac_three_tips", "median_dist_cm", "ok")
QUALITY_KEYS += ("reason",)
VERDICT_KEYS = ("sr_grasp", "sr_follow", "ep_m", "er_deg", "dtw_distance", "tsr_success")
VERDICT_KEYS += ("failure_reasons",)
# Thumb CMC and MCPs in the palm frame (x radial, y distal, z palmar normal), metres.
BASES = {1: (0.020, 0.030, 0.0), 5: (0.022, 0.090, 0.0), 9: (0.0, 0.095, 0.0)}
BASES |= {13: (-0.022, 0.090, 0.0), 17: (-0.042, 0.080, 0.0)}
FRACTIONS = (0.4, 0.7)  # the two middle joints of a finger, from its base joint to the tip
CAM_FROM_TABLE = Rotation.from_euler("xyz", [145.0, 10.0, -20.0], degrees=True)
CAM_POS_TABLE = np.array([0.15, -0.35, 0.85])  # the camera's centre, table frame
TABLE = RigidTransform(CAM_FROM_TABLE.as_matrix().T, CAM_POS_TABLE)  # camera -> table
CAMERA = TABLE.inverse()
Args, Rng = argparse.Namespace, np.random.Generator


def keypoints_of(demo: Demonstration) -> np.ndarray:
    """(T, 21, 3) MediaPipe-order keypoints of the demo's wrist, palm frame and fingertips."""
    kp = np.empty((demo.num_frames, 21, 3))
    kp[:, WRIST_21] = demo.wrist_pos_world
    for finger, base in enumerate((1, 5, 9, 13, 17)):
        root = demo.wrist_pos_world + demo.palm_rot_world @ np.asarray(BASES[base])
        tip = demo.fingertips_world[:, finger]
        kp[:, base], kp[:, base + 3] = root, tip
        for k, f in enumerate(FRACTIONS):
            kp[:, base + 1 + k] = root + f * (tip - root)
    return kp


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-frame geodesic angle (deg) between (T, 3, 3) rotations."""
    return np.degrees(Rotation.from_matrix(np.einsum("tji,tjk->tik", a, b)).magnitude())


def demo_errors(demo: Demonstration, ref: Demonstration) -> dict[str, float]:
    """Mean tip/wrist/object mm and palm/object deg of ``demo`` from ``ref`` (same frames)."""

    def mm(a: np.ndarray, b: np.ndarray) -> float:
        return float(1000 * np.linalg.norm(a - b, axis=-1).mean())

    rot, ref_rot = (Rotation.from_quat(d.object_quat_wxyz[:, [1, 2, 3, 0]]) for d in (demo, ref))
    return {
        "tips_mm": mm(demo.fingertips_world, ref.fingertips_world),
        "wrist_mm": mm(demo.wrist_pos_world, ref.wrist_pos_world),
        "palm_deg": float(angle_deg(demo.palm_rot_world, ref.palm_rot_world).mean()),
        "obj_mm": mm(demo.object_pos_world, ref.object_pos_world),
        "obj_deg": float(np.degrees((rot.inv() * ref_rot).magnitude()).mean()),
    }


def add_noise(
    kp: np.ndarray, pos: np.ndarray, rot: np.ndarray, rest_end: int, args: Args, rng: Rng
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """Jittered keypoints and positions, rotation spikes at rest; the spiked frames."""
    kp = kp + rng.normal(scale=args.jitter_m / 3, size=kp.shape)
    pos = pos + rng.normal(scale=args.jitter_m / 3, size=pos.shape)
    spikes: list[int] = []
    for t in rng.permutation(np.arange(1, rest_end)).tolist():  # ~1 per spike_every, >= 4 apart
        if len(spikes) < max(1, round((rest_end - 1) / args.spike_every)):
            spikes += [t] if all(abs(t - u) >= 4 for u in spikes) else []
    spikes.sort()
    axes = rng.normal(size=(len(spikes), 3))
    rotvec = np.radians(args.spike_deg) * axes / np.linalg.norm(axes, axis=1, keepdims=True)
    rot = rot.copy()
    rot[spikes] = rot[spikes] @ Rotation.from_rotvec(rotvec).as_matrix()
    return kp, pos, rot, spikes


def keypoint_entries(
    raw: dict,
    raw_entry: dict,
    demo: Demonstration,
    tracks: dict,
    folder: Path,
    cutoff_hz: float | None = None,
) -> dict[str, Entry]:
    """The ``kp`` and ``kp_noisy`` entries, written to ``folder/manifest.yaml`` and loaded back."""
    common = dict(kind="keypoints", keypoint_order="mediapipe", quat_order="xyzw")
    common |= dict(object_mesh=demo.object_mesh, fps=float(demo.fps), licence=demo.licence)
    common |= dict(task=demo.task, camera_to_table=TABLE.as_list())  # given, not estimated
    if cutoff_hz is not None:
        common |= dict(conditioning={"cutoff_hz": cutoff_hz})
    entries = []
    for name, (kp, pos, rot) in tracks.items():
        hand, poses = folder / f"hand_{name}.npy", folder / f"object_{name}.npy"
        np.save(hand, CAMERA.points(kp))
        quat = Rotation.from_matrix(CAMERA.rotations(rot)).as_quat()  # xyzw
        np.save(poses, np.concatenate([CAMERA.points(pos), quat], axis=1))
        source = common | {"hand": str(hand), "object_poses": str(poses)}
        settings = {k: v for k, v in raw_entry.items() if k not in ("id", "source")}
        entries.append({"id": f"{raw_entry['id']}.{name}", "source": source, **settings})
    path = folder / "manifest.yaml"
    doc = {"output": str(folder / "out"), "defaults": raw.get("defaults") or {}, "entries": entries}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    manifest = load_manifest(path)
    if manifest.invalid:
        raise SystemExit(f"bench_keypoints: {path}: {manifest.invalid[0].problems}")
    return {e.id.rsplit(".", 1)[1]: e for e in manifest.entries}


def evaluate(entry: Entry, demo: Demonstration) -> dict:
    """Quality of ``demo`` and its verdict through the entry's pipeline, as one row."""
    q = demonstration_quality(entry.source, demo)
    start = time.perf_counter()
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    episode = pipeline.transfer_stage(entry, demo, proposal, scene)
    v = pipeline.judge_stage(entry, demo, episode)
    row = {k: getattr(q, k) for k in QUALITY_KEYS} | {k: getattr(v, k) for k in VERDICT_KEYS}
    return row | {"success": v.success, "seconds": time.perf_counter() - start}


def run_task(entry: Entry, raw: dict, raw_entry: dict, work: Path, args: Args) -> dict:
    clean = pipeline.source_stage(entry)
    kp = keypoints_of(clean)
    rot = Rotation.from_quat(clean.object_quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
    built = palm_frame(kp[:, WRIST_21], kp[:, INDEX_MCP_21], kp[:, RING_MCP_21])
    moving = moving_mask(clean.object_pos_world, clean.object_quat_wxyz)
    rest_end = int(np.argmax(moving)) if moving.any() else clean.num_frames
    rng = np.random.default_rng([args.seed, zlib.crc32(entry.id.encode())])
    noisy = add_noise(kp, clean.object_pos_world, rot, rest_end, args, rng)
    (folder := work / entry.id).mkdir(parents=True, exist_ok=True)
    tracks = {"kp": (kp, clean.object_pos_world, rot), "kp_noisy": noisy[:3]}
    entries = keypoint_entries(raw, raw_entry, clean, tracks, folder, args.cutoff_hz)
    tips_err = np.linalg.norm(kp[:, list(TIPS_21)] - clean.fingertips_world, axis=-1)
    row: dict = {"entry": entry.id, "frames": clean.num_frames, "rest_frames": rest_end}
    row |= {"spike_frames": noisy[3], "built_tips_mm": float(1000 * tips_err.max())}
    row |= {"built_palm_deg": float(angle_deg(built, clean.palm_rot_world).max())}
    row["clean"] = evaluate(entry, clean)
    for name, kp_entry in entries.items():
        try:
            demo = pipeline.source_stage(kp_entry)
        except PkdaError as exc:
            row[name] = {"error": str(exc)}
            continue
        row[name] = {**evaluate(kp_entry, demo), "vs_clean": demo_errors(demo, clean)}
        row[name]["conditioning"] = demo.extra.get("conditioning", {})
    return row


def num(x: float | None, fmt: str) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


HEADER = (
    f"{'task':<18} {'variant':<8} {'mov':>3} {'th+1':>4} {'>=3':>4} {'med cm th/ix/mi/ri/li':<24}"
    f" {'ok':>3} | {'Grasp':>5} {'Follow':>6} {'Ep m':>6} {'Er deg':>6} {'TSR':>3} {'Succ':>4}"
    f" | {'tip mm':>6} {'palm d':>6} {'obj mm':>6} {'obj d':>6}  notes"
)


def yn(flag: bool) -> str:
    return "yes" if flag else "no"


def print_task(row: dict) -> None:
    kp = row["kp"].get("vs_clean", {})
    print(
        f"{row['entry']}: {row['frames']} frames, at rest {row['rest_frames']}, spikes at "
        f"{row['spike_frames']}; keypoints built: tips {row['built_tips_mm']:.1g} mm, palm "
        f"{row['built_palm_deg']:.1g} deg; read back clean (conditioned): tips "
        f"{num(kp.get('tips_mm'), '.1f')} mm, wrist {num(kp.get('wrist_mm'), '.1f')} mm, palm "
        f"{num(kp.get('palm_deg'), '.2f')} deg from the clean demo (means)"
    )
    for name in VARIANTS:
        r = row[name]
        if "error" in r:
            print(f"{row['entry'][:18]:<18} {name:<8} source failed: {r['error'][:200]}")
            continue
        med, d = "/".join(f"{x:.1f}" for x in r["median_dist_cm"]), r.get("vs_clean", {})
        notes = "; ".join(([r["reason"]] if r["reason"] else []) + r["failure_reasons"])
        if "conditioning" in r:
            c = r["conditioning"]
            notes = (
                f"cond: outl {c['object_outlier_frames']} held {c['object_still_frames']}; " + notes
            )
        cells = [f"{row['entry'][:18]:<18} {name:<8} {r['num_moving']:>3}"]
        cells += [f"{r['frac_thumb_plus_one']:4.2f} {r['frac_three_tips']:4.2f} {med:<24}"]
        cells += [f"{yn(r['ok']):>3} | {yn(r['sr_grasp']):>5} {yn(r['sr_follow']):>6}"]
        cells += [f"{num(r['ep_m'], '6.3f'):>6} {num(r['er_deg'], '6.1f'):>6}"]
        cells += [f"{yn(r['tsr_success']):>3} {yn(r['success']):>4} |"]
        cells += [
            f"{num(d.get(k), '6.1f'):>6}" for k in ("tips_mm", "palm_deg", "obj_mm", "obj_deg")
        ]
        print(" ".join(cells) + f"  {notes[:150]}", flush=True)


def verdict_of(r: dict) -> Verdict:
    return Verdict(**{k: r[k] for k in VERDICT_KEYS}, intentions_human=[], intentions_robot=[])


def print_totals(rows: list[dict]) -> None:
    print(
        f"\n{'variant':<8} {'n':>3} {'demo ok':>7} {'th+1 med':>8} {'med cm th/ix/mi/ri/li':<24}"
        f" {'SR Grasp':>8} {'SR Follow':>9} {'TSR':>6} {'Success':>7} {'Ep m med':>8}"
        f" {'Er d med':>8}"
    )
    for name in VARIANTS:
        ok = [r[name] for r in rows if "error" not in r[name]]
        s = summarise([verdict_of(r) for r in ok])
        med = "/".join(
            f"{x:.1f}" for x in np.median([r["median_dist_cm"] for r in ok], axis=0).reshape(-1)
        ) if ok else "-"  # fmt: skip
        th1 = num(float(np.median([r["frac_thumb_plus_one"] for r in ok])) if ok else None, ".2f")
        print(
            f"{name:<8} {len(ok):>3} {sum(r['ok'] for r in ok):>7} {th1:>8} {med:<24} "
            f"{s['sr_grasp']:7.0f}% {s['sr_follow']:8.0f}% {s['tsr']:5.0f}% {s['success']:6.0f}% "
            f"{num(s['ep_m_grasped_median'], '.3f'):>8} {num(s['er_deg_grasped_median'], '.1f'):>8}"
        )
        if len(ok) < len(rows):
            print(f"{name:<8} source failed on {len(rows) - len(ok)} task(s)")
    keys = ("sr_grasp", "sr_follow", "tsr_success", "success")
    for other in VARIANTS[1:]:
        pairs = [(r["clean"], r[other]) for r in rows if "error" not in r[other]]
        same = sum(a["success"] == b["success"] for a, b in pairs)
        every = sum(all(a[k] == b[k] for k in keys) for a, b in pairs)
        print(
            f"clean vs {other}: success agrees on {same}/{len(rows)} tasks, "
            f"all of Grasp/Follow/TSR/Success on {every}/{len(rows)}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("manifest", nargs="?", default="manifests/tcdm40_retarget_only.yaml")
    parser.add_argument("--tasks", default="", help="comma-separated entry ids (default: all)")
    parser.add_argument("--limit", type=int, default=10, help="the first N entries (0: all)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--jitter-m", type=float, default=0.02, help="3 sigma of the jitter")
    parser.add_argument("--spike-deg", type=float, default=30.0)
    parser.add_argument("--spike-every", type=float, default=6.0, help="rest frames per spike")
    parser.add_argument(
        "--cutoff-hz",
        type=float,
        default=None,
        help="the keypoints source's conditioning.cutoff_hz (default: the source's own)",
    )
    parser.add_argument("--work", default="", help="folder for the tracks (default: a temp one)")
    parser.add_argument("--rows", default="", help="JSON lines: append per task, skip those there")
    args = parser.parse_args(argv)

    manifest = load_manifest(args.manifest)
    raw = yaml.safe_load(Path(args.manifest).read_text())
    raw_entries = {e["id"]: e for e in raw["entries"]}
    entries = manifest.entries
    if args.tasks:
        wanted = [t.strip() for t in args.tasks.split(",") if t.strip()]
        missing = set(wanted) - {e.id for e in entries}
        if missing:
            print(f"bench_keypoints: unknown entries {sorted(missing)}", file=sys.stderr)
            return 2
        entries = [e for e in entries if e.id in wanted]
    if args.limit:
        entries = entries[: args.limit]
    work = Path(args.work or tempfile.mkdtemp(prefix="bench_keypoints_"))
    old = Path(args.rows).read_text() if args.rows and Path(args.rows).exists() else ""
    done: dict[str, dict] = {}
    for line in old.splitlines():
        try:
            row = json.loads(line)
            done[row["entry"]] = row
        except json.JSONDecodeError:  # a half-written last line
            pass
    coacd.set_log_level("error")
    print(f"tracks under {work}; jitter {args.jitter_m} m (3 sigma), spikes {args.spike_deg} deg")
    print(HEADER, flush=True)
    rows = []
    for entry in entries:
        if entry.id in done:
            rows.append(done[entry.id])
            print("(resumed)", end=" ")
        else:
            rows.append(run_task(entry, raw, raw_entries[entry.id], work, args))
            if args.rows:
                with open(args.rows, "a") as f:
                    f.write(json.dumps(rows[-1], default=float) + "\n")
        print_task(rows[-1])
    print_totals(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
