"""Replays variants of transferred entries from their stored artifacts, with this checkout's code.

    .venv/bin/python tools/replay_variants.py manifests/tcdm40_pkda.yaml --out OUT --tasks a,b
        [--count 100] [--variants '{object_yaw_deg: [0, 0]}'] [--world] [--hand allegro]
        [--fine-tune ENV_STEPS] [--robust ENV_STEPS]

``pkda-datagen`` keys every artifact with a digest of the package code, so after a change to how
variants are made, the runner would train every source entry again before making a variant.
This tool measures the variant method alone: it reads each source entry's stored ``source``,
``propose`` and ``grasp`` artifacts from ``OUT/work/<entry>`` (written by ``pkda-datagen`` or
``tools/bench_variants.py``, with any code version), makes ``--count`` variants exactly as a
variant entry does (:mod:`pkda_datagen.variants.stages`, the same draws as the runner's for the
same ranges and seed), plays and judges them, and prints the successes per entry.  ``--world``
also plays each variant with the policy observing in world coordinates (no
:class:`~pkda_datagen.adapt.frame.SourceFrame`), for comparison.  The ranges are those of
``tools/bench_variants.py`` (its ``DEFAULT_RANGES`` under the manifest's, ``--variants`` on top).
``--robust N`` first trains the entry's robust residual (``variants.robust_env_steps: N``,
:mod:`pkda_datagen.variants.robust`, on all cores) from the stored grasp and plays every variant
with it as well (the ``robust`` column), beside the stored policy; its training time is printed
apart and not in the CPU seconds per variant.
``--open-loop`` also plays each variant with the source episode's own residual actions, step by
step from the variant's pre-grasp, through the source frame (the ``open loop`` column): the stored
policy is played once in the source scene and what it did is replayed, so the residual does not
react to the variant's scene (MimicGen's replay of the source actions, on top of the re-proposed
approach); the closed-loop replay is the ``source frame`` column.
CPU seconds are ``time.process_time`` of this process per variant and mode.  Nothing is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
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
import yaml  # noqa: E402
from bench_variants import variant_settings  # noqa: E402

from pkda_datagen import artifacts as art  # noqa: E402
from pkda_datagen.adapt.transfer import replay_grasp  # noqa: E402
from pkda_datagen.manifest import expand_variants, load_manifest  # noqa: E402
from pkda_datagen.pipeline import judge_stage, primary_in_scene_order  # noqa: E402
from pkda_datagen.variants import stages  # noqa: E402
from pkda_datagen.variants.robust import robust_residual, wants_robust  # noqa: E402
from pkda_datagen.worker import for_transfer  # noqa: E402


def starts_episode(obs) -> bool:
    """Whether ``obs`` is a grasp phase's first observation: its normalised time, the last value of
    the paper's observation (:meth:`~pkda_datagen.adapt.env.GraspTask.observe`), is 0 only at the
    pre-grasp.  ``adapt.observe_grip`` appends further values (:func:`replay` refuses it)."""
    return float(obs[-1]) == 0.0


class RecordedResidual:
    """A residual policy that records the actions it takes in its latest episode (the source
    episode's residual)."""

    def __init__(self, policy) -> None:
        self.policy = policy
        self.actions: list[np.ndarray] = []

    def predict(self, obs, deterministic: bool = True):
        if starts_episode(obs):
            self.actions = []
        action, state = self.policy.predict(obs, deterministic=deterministic)
        self.actions.append(np.array(action, np.float32))
        return action, state


class OpenLoopResidual:
    """The recorded residual actions, one per grasp-phase step from the pre-grasp on (the last
    kept when a longer grasp phase asks for more), whatever the observation."""

    def __init__(self, actions: list[np.ndarray]) -> None:
        if not actions:
            raise ValueError("no recorded residual actions to replay")
        self.actions = actions
        self.step = 0

    def predict(self, obs, deterministic: bool = True):
        if starts_episode(obs):
            self.step = 0
        action = self.actions[min(self.step, len(self.actions) - 1)]
        self.step += 1
        return action, None


def source_residual(entry, demo, proposal, grasp) -> list[np.ndarray]:
    """The stored policy's residual actions in the source entry's own episode, played as the
    source entry's episode is (:func:`~pkda_datagen.adapt.transfer.replay_grasp` in its own scene,
    unmoved: the stored hand-over and planner mode)."""
    from pkda_datagen.pipeline import scene_for

    scene = scene_for(entry, demo)
    recorder = RecordedResidual(grasp.model)
    replay_grasp(
        entry.settings,
        demo,
        proposal,
        scene,
        primary_in_scene_order(proposal, scene),
        dataclasses.replace(grasp, model=recorder),
    )
    return recorder.actions


def replay(entry, out: Path, modes: tuple[str, ...], fine_tune_env_steps: int = 0) -> dict:
    """Successes per mode over the entry's variants, and CPU seconds per variant and mode."""
    store = art.EntryStore(out, entry.id)
    missing = [s for s in ("source", "propose", "grasp") if not (store.dir / art.FILES[s]).exists()]
    if missing:
        raise SystemExit(f"{store.dir}: no stored {', '.join(missing)}; run the entry first")
    demo = art.demo_from_bytes(store.read("source"))
    proposal = art.proposal_from_bytes(store.read("propose"))
    grasp = art.grasp_from_bytes(store.read("grasp"))
    grasps = dict.fromkeys(modes, grasp)
    robust_note = ""
    if "robust" in modes and not wants_robust(entry, grasp):
        robust_note = "no pre-grasp: no robust residual, the robust column replays the stored grasp"
    elif "robust" in modes:
        result = robust_residual(for_transfer(entry), demo, proposal, grasp)
        robust_note = result.note()
        if result.model is not None:
            grasps["robust"] = dataclasses.replace(grasp, model=result.model)
    if "open loop" in modes and entry.settings.adapt.observe_grip:
        raise SystemExit(
            f"{entry.id}: --open-loop finds each episode's start by the observation's last value "
            "(the normalised time), which adapt.observe_grip moves; replay without it"
        )
    if "open loop" in modes and grasp.model is not None:
        actions = source_residual(entry, demo, proposal, grasp)
        grasps["open loop"] = dataclasses.replace(grasp, model=OpenLoopResidual(actions))
    successes = dict.fromkeys(modes, 0)
    variants = expand_variants([entry], [])[1:]
    start = time.process_time()
    for variant in variants:
        moved = stages.variant_source_stage(variant, demo)
        moved_proposal = stages.variant_propose_stage(variant, demo, proposal, grasp, moved)
        for mode in modes:
            scene = stages.variant_scene(variant, moved)
            episode = replay_grasp(
                variant.settings,
                moved,
                moved_proposal,
                scene,
                primary_in_scene_order(moved_proposal, scene),
                grasps[mode],
                source_motion=None if mode == "world" else stages.moved_by(moved),
                fine_tune_env_steps=fine_tune_env_steps,
            )
            successes[mode] += judge_stage(variant, moved, episode).success
    cpu = (time.process_time() - start) / max(1, len(variants) * len(modes))
    return {"variants": len(variants), "successes": successes, "cpu_s": cpu, "note": robust_note}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("manifest")
    parser.add_argument("--out", required=True, help="output folder holding work/<entry>")
    parser.add_argument("--tasks", required=True, help="comma-separated entry ids")
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--variants", default="", help="YAML mapping of variants: settings")
    parser.add_argument("--world", action="store_true", help="also play without the source frame")
    parser.add_argument(
        "--hand", default="", help="override every entry's hand (as bench_variants)"
    )
    parser.add_argument(
        "--fine-tune", type=int, default=0, help="variants.fine_tune_env_steps for failing variants"
    )
    parser.add_argument(
        "--open-loop",
        action="store_true",
        help="also replay the source episode's residual actions open loop",
    )
    parser.add_argument(
        "--robust",
        type=int,
        default=0,
        help="variants.robust_env_steps: also play the robust residual",
    )
    args = parser.parse_args()
    manifest = load_manifest(args.manifest)
    entries = {e.id: e for e in manifest.entries if e.parent_id is None}
    override = {**(yaml.safe_load(args.variants) if args.variants else {}), "count": args.count}
    if args.robust:
        override["robust_env_steps"] = args.robust
    modes = ("world", "source frame") if args.world else ("source frame",)
    if args.open_loop:
        modes = (*modes, "open loop")
    if args.robust:
        modes = (*modes, "robust")
    print(f"{'entry':<22} {'variants':>8} " + " ".join(f"{m:>13}" for m in modes) + " cpu s/var")
    totals = dict.fromkeys(modes, 0)
    made = 0
    for task in args.tasks.split(","):
        if task not in entries:
            parser.error(f"unknown entry {task!r}")
        entry = entries[task]
        settings = variant_settings(entry, override)
        update: dict = {"variants": settings, **({"hand": args.hand} if args.hand else {})}
        entry = dataclasses.replace(entry, settings=entry.settings.model_copy(update=update))
        result = replay(entry, Path(args.out), modes, args.fine_tune)
        made += result["variants"]
        cells = []
        for mode in modes:
            totals[mode] += result["successes"][mode]
            cells.append(f"{result['successes'][mode]:>13}")
        print(
            f"{task:<22} {result['variants']:>8} " + " ".join(cells) + f" {result['cpu_s']:9.2f}",
            flush=True,
        )
        if result["note"]:
            print(f"  {task}: {result['note']}", flush=True)
    rates = " ".join(f"{100 * totals[m] / max(1, made):12.1f}%" for m in modes)
    print(f"{'total':<22} {made:>8} {rates}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
