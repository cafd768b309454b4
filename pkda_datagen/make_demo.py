"""``pkda-datagen make-demo``: write a Demonstration ``.npz`` from keypoint and object-pose arrays.

Examples::

    pkda-datagen make-demo --keypoints hand.npy --object-pose bottle_pose.npy --quat-order xyzw \\
        --mesh bottle.obj --fps 30 --licence CC-BY-4.0 --out bottle.npz
    pkda-datagen make-demo --keypoints hand.csv --keypoint-order mano --object-pose pose.csv \\
        --quat-order wxyz --mesh mug.obj --fps 25 --licence "my lab, research only" --out mug.npz

Inputs (metres, world frame with z up and the table top at z = 0; see
``docs/demonstration-format.md``):

- ``--keypoints``: ``.npy`` of shape (T, 21, 3), or ``.csv`` with T rows of 63
  numbers (x, y, z of each keypoint in turn), in ``--keypoint-order``;
- ``--object-pose``: ``.npy`` of shape (T, 7) (x, y, z then the quaternion in
  ``--quat-order``) or (T, 4, 4) (object-to-world matrices), or ``.csv`` with T
  rows of 7 numbers.

Then run it with ``source: {kind: demo, path: OUT}``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pkda_datagen.capture import (
    demonstration_from_arrays,
    keypoints_from_array,
    object_poses_from_array,
    read_array_file,
)
from pkda_datagen.errors import PkdaError
from pkda_datagen.sources.mano import KEYPOINT_ORDERS


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="pkda-datagen make-demo",
        description=__doc__.splitlines()[0],
        epilog="See docs/demonstration-format.md for the fields, frames, units and checks.",
    )
    p.add_argument(
        "--keypoints",
        type=Path,
        required=True,
        help="(T, 21, 3) .npy or (T, 63) .csv, metres, world",
    )
    p.add_argument(
        "--keypoint-order",
        choices=sorted(KEYPOINT_ORDERS),
        default="mediapipe",
        help="mediapipe: wrist, thumb CMC..tip, index MCP..tip, ...; mano: 16 MANO joints then 5 tips",
    )
    p.add_argument(
        "--object-pose",
        type=Path,
        required=True,
        help="(T, 7) pos + quaternion, or (T, 4, 4) matrices",
    )
    p.add_argument(
        "--quat-order",
        choices=("wxyz", "xyzw"),
        required=True,
        help="order of the quaternion in --object-pose rows (required: it cannot be guessed)",
    )
    p.add_argument(
        "--mesh", type=Path, required=True, help="object mesh in the object frame, metres"
    )
    p.add_argument("--fps", type=float, required=True, help="frames per second of the arrays")
    p.add_argument(
        "--licence", required=True, help="terms of your data (written into the dataset card)"
    )
    p.add_argument(
        "--source-id", default="", help="a name for this capture (default: the output's stem)"
    )
    p.add_argument("--task", default="", help="task text, e.g. 'pick up the bottle'")
    p.add_argument("--out", type=Path, required=True, help="the .npz to write")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        keypoints = keypoints_from_array(read_array_file(args.keypoints, "keypoints"))
        pos, quat = object_poses_from_array(
            read_array_file(args.object_pose, "object pose"), args.quat_order
        )
        demo = demonstration_from_arrays(
            fps=args.fps,
            hand_keypoints_world=keypoints,
            keypoint_order=args.keypoint_order,
            object_pos_world=pos,
            object_quat=quat,
            quat_order="wxyz",
            object_mesh=args.mesh.resolve(),
            licence=args.licence,
            source_id=args.source_id or args.out.stem,
            task=args.task,
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        demo.save(args.out)
    except PkdaError as exc:
        print(f"pkda-datagen make-demo: {exc}", file=sys.stderr)
        return 2
    from pkda_datagen.sources.quality import quality

    q = quality(demo)
    print(
        f"wrote {args.out}: {demo.num_frames} frames at {demo.fps:g} fps, "
        f"{len(demo.contact_fingers)} contact points, grasp frame {demo.extra.get('grasp_frame')}"
    )
    print(("quality: ok" if q.ok else f"quality: flagged: {q.reason}") + f"  ({q.line().strip()})")
    return 0
