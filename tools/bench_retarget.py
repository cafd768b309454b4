"""Retargeting accuracy and speed per hand over the 40 TCDM tasks of PKDA Table 6.

Example::

    MENAGERIE_ROOT=../shared/menagerie taskset -c 0 .venv/bin/python tools/bench_retarget.py
    .venv/bin/python tools/bench_retarget.py --hands adroit --tasks 5

Each task (``binoculars-pass`` -> MyoDM ``binoculars_pass1``) is loaded from the
grab-myodm source and retargeted with the default settings.  Per hand it prints
the mean and 95th percentile fingertip error in mm (over mapped fingers and all
frames), the mean palm-orientation error in degrees, and the median over tasks of
the retargeting frames per second (frame 0's multi-start included).  BLAS threads
are pinned to 1 so the run uses one core; pin the process with ``taskset -c 0``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import sys
from pathlib import Path

import numpy as np

os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)

from pkda_datagen.errors import PkdaError  # noqa: E402
from pkda_datagen.hands import load_hand  # noqa: E402
from pkda_datagen.poses import object_to_world  # noqa: E402
from pkda_datagen.propose.retarget import Retargeter  # noqa: E402
from pkda_datagen.sources import load_demonstration  # noqa: E402
from pkda_datagen.sources.grab_myodm import GrabMyoDMInput, available_tasks  # noqa: E402

TCDM_TASKS = (  # PKDA Table 6
    "airplane-fly1",
    "airplane-pass1",
    "alarmclock-lift",
    "alarmclock-see1",
    "banana-pass1",
    "binoculars-pass",
    "cup-drink1",
    "cup-pour1",
    "duck-inspect1",
    "duck-lift",
    "elephant-pass1",
    "eyeglasses-pass1",
    "flashlight-lift",
    "flashlight-on2",
    "flute-pass1",
    "fryingpan-cook2",
    "hammer-use1",
    "hand-inspect1",
    "headphones-pass1",
    "stamp-stamp1",
    "knife-chop1",
    "lightbulb-pass1",
    "mouse-lift",
    "mouse-use1",
    "mug-drink3",
    "piggybank-use1",
    "scissors-use1",
    "spheremedium-lift",
    "stapler-lift",
    "toothbrush-lift",
    "toothpaste-lift",
    "toruslarge-inspect1",
    "train-play1",
    "watch-lift",
    "waterbottle-lift",
    "waterbottle-shake1",
    "wineglass-drink1",
    "wineglass-drink2",
    "wineglass-toast1",
    "stanfordbunny-inspect1",
)


def myodm_task(tcdm_name: str, available: list[str]) -> str:
    """``duck-lift`` -> ``duck_lift``; a name without a take number gets ``1``."""
    name = tcdm_name.replace("-", "_")
    for candidate in (name, name + "1"):
        if candidate in available:
            return candidate
    raise PkdaError(f"TCDM task {tcdm_name!r} has no MyoDM file (tried {name}, {name}1)")


def bench_hand(hand: str, tasks: list[str]) -> dict[str, float]:
    retargeter = Retargeter(load_hand(hand))
    tips, palms, fps, contact = [], [], [], []
    for task in tasks:
        demo = load_demonstration(GrabMyoDMInput(kind="grab-myodm", task=task), task)
        result = retargeter.retarget(demo)
        tips.append(result.fingertip_error_m.ravel())
        palms.append(result.palm_error_rad)
        fps.append(result.frames_per_second)
        contact.append(contact_point_errors(retargeter, demo, result.q))
    tip_mm = 1000.0 * np.concatenate(tips)
    contact_mm = 1000.0 * np.concatenate(contact)
    return {
        "tip_mean": float(tip_mm.mean()),
        "tip_p95": float(np.percentile(tip_mm, 95)),
        "palm_deg": float(np.degrees(np.concatenate(palms)).mean()),
        "fps": float(np.median(fps)),
        "contact_mean": float(contact_mm.mean()) if contact_mm.size else float("nan"),
    }


def contact_point_errors(retargeter: Retargeter, demo, q: np.ndarray) -> np.ndarray:
    """At the demonstration's grasp frame: robot fingertip to the human contact point (m), per mapped finger."""
    frame = int(demo.extra.get("grasp_frame", 0))
    tips = retargeter.fingertips_at(q[frame])
    contacts_world = object_to_world(
        demo.contacts_obj, demo.object_pos_world[frame], demo.object_quat_wxyz[frame]
    )
    errors = [
        np.linalg.norm(tips[retargeter.finger_index.index(finger)] - point)
        for point, finger in zip(contacts_world, demo.contact_fingers)
        if finger in retargeter.finger_index
    ]
    return np.array(errors)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hands", nargs="+", default=["adroit", "allegro", "leap"])
    parser.add_argument("--tasks", type=int, default=len(TCDM_TASKS), help="first N TCDM tasks")
    args = parser.parse_args(argv)
    available = available_tasks()
    tasks = [myodm_task(t, available) for t in TCDM_TASKS[: args.tasks]]
    print(f"{len(tasks)} TCDM tasks; one process, BLAS threads = {os.environ['OMP_NUM_THREADS']}")
    print(
        f"{'hand':<8} {'tip mean mm':>11} {'tip p95 mm':>10} {'palm deg':>8} {'fps (median)':>12} "
        f"{'contact mm':>10}"
    )
    for hand in args.hands:
        row = bench_hand(hand, tasks)
        print(
            f"{hand:<8} {row['tip_mean']:>11.2f} {row['tip_p95']:>10.2f} {row['palm_deg']:>8.2f} {row['fps']:>12.0f} "
            f"{row['contact_mean']:>10.1f}"
        )
    print(
        "contact mm: at each task's grasp frame, robot fingertip to the human contact point on the object "
        "surface (mean over mapped fingers with a contact)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
