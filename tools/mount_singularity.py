"""How close the wrist mount's hinge chain comes to its singularity, per task and hand.

The mount's three hinges are intrinsic X-Y-Z Euler angles (``hands.py``, ``R = Rx Ry Rz``): singular
where the middle angle is +-90 deg, i.e. where the third hinge's axis (the mount's z) points along
the first one's (the world x).  A chain whose first hinge turns about the vertical would make the
variants' turn about the vertical an exact symmetry (only the first angle changes); it is singular
where its third hinge's axis points straight up or down.  If each hand were turned on its mount so
that a palm-frame direction ``u`` (radial, distal, normal of ``pkda_datagen.palm``) lay along that
axis, its middle angle at any palm pose would be ``asin(|z . R_palm u|)``, the same for every hand.

For the demonstrations of the given manifests this prints:

- for such a vertical-first chain: the palm direction that their palm poses keep farthest from
  vertical (the worst middle angle over all frames of all tasks, minimised over directions),
  fitted on the first manifest only, and how it and ``--direction`` do on each manifest: worst and
  median over the tasks of each task's largest middle angle, and how many tasks exceed 1.3 and
  1.45 rad;
- with ``--hand H``: the middle angle of today's X-Y-Z chain, read from the retargeted mount
  trajectories of hand H, as retargeted and with the whole demonstration turned by ``--yaw-deg``
  either way about the vertical (the variants' turn).

No simulation; the retargeting runs when ``--hand`` is given (a few seconds per task).

    .venv/bin/python tools/mount_singularity.py manifests/tcdm40_pkda.yaml manifests/myodm_val20.yaml \\
        [--direction -0.2,0.6,0.77] [--hand adroit]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pkda_datagen import pipeline  # noqa: E402
from pkda_datagen.manifest import load_manifest  # noqa: E402
from pkda_datagen.poses import euler_xyz_to_mat  # noqa: E402

#: The direction fitted on the TCDM-40 palm poses, rounded (docs/variants.md, "The mount's chain").
FITTED_PALM_DIRECTION = "-0.2,0.6,0.77"


def sphere_directions(n: int = 40_000) -> np.ndarray:
    """About ``n / 2`` unit vectors spread evenly over the upper half sphere (u and -u are alike)."""
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5**0.5) * i
    u = np.stack(
        [np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], axis=1
    )
    return u[u[:, 2] >= 0]


def middle_angles_rad(vertical_rows: list[np.ndarray], directions: np.ndarray) -> np.ndarray:
    """Per task (rows) and direction (columns): the largest middle angle over the task's frames.
    ``vertical_rows[k] (T, 3)``: the world z row of each frame's rotation (``R[2, :]``)."""
    return np.arcsin(
        np.clip(np.stack([np.abs(rows @ directions.T).max(axis=0) for rows in vertical_rows]), 0, 1)
    )


def summary(angles: np.ndarray) -> str:
    return (
        f"worst {angles.max():.2f} rad, median {np.median(angles):.2f}, "
        f"> 1.3 rad: {int((angles > 1.3).sum())}, > 1.45 rad: {int((angles > 1.45).sum())} "
        f"of {angles.size}"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("manifests", nargs="+")
    parser.add_argument(
        "--direction",
        default=FITTED_PALM_DIRECTION,
        help="palm-frame direction to report",
    )
    parser.add_argument("--hand", default="", help="also read the retargeted mount of this hand")
    parser.add_argument("--yaw-deg", type=float, default=20.0)
    args = parser.parse_args()
    direction = np.array([float(c) for c in args.direction.split(",")])
    direction /= np.linalg.norm(direction)

    # each manifest's source entries with their demonstrations (hand-independent: loaded once)
    sources = {
        path: [
            (entry, pipeline.source_stage(entry))
            for entry in load_manifest(path).entries
            if entry.parent_id is None
        ]
        for path in args.manifests
    }
    palm_rows = {
        path: [np.asarray(demo.palm_rot_world)[:, 2, :] for _, demo in items]
        for path, items in sources.items()
    }

    candidates = sphere_directions()
    fit_on = args.manifests[0]
    worst = middle_angles_rad(palm_rows[fit_on], candidates).max(axis=0)
    fitted = candidates[int(worst.argmin())]
    print(f"palm poses of the demonstrations (any hand); fitted on {fit_on}:")
    print(f"  fitted direction (radial, distal, normal): {np.round(fitted, 3).tolist()}")
    for path, rows in palm_rows.items():
        for name, u in (("fitted", fitted), (f"direction {args.direction}", direction)):
            print(f"  {path}: {name}: {summary(middle_angles_rad(rows, u[None])[:, 0])}")

    if args.hand:
        from scipy.spatial.transform import Rotation

        print(f"\nretargeted mount of {args.hand}, today's X-Y-Z chain:")
        for path, items in sources.items():
            per_yaw: dict[float, list[float]] = {0.0: [], args.yaw_deg: [], -args.yaw_deg: []}
            for entry, demo in items:
                entry = dataclasses.replace(
                    entry, settings=entry.settings.model_copy(update={"hand": args.hand})
                )
                proposal = pipeline.propose_stage(entry, demo)
                rot = euler_xyz_to_mat(proposal.q_control[:, 3:6])
                for yaw in per_yaw:
                    turned = Rotation.from_euler("z", yaw, degrees=True).as_matrix() @ rot
                    # the middle angle of the chain: asin(|x . R e_z|), R e_z the third hinge's axis
                    middle = np.arcsin(np.clip(np.abs(turned[:, 0, 2]).max(), 0, 1))
                    per_yaw[yaw].append(float(middle))
            for yaw, values in per_yaw.items():
                print(f"  {path}, turned {yaw:+g} deg: {summary(np.array(values))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
