"""Closed-loop proof of the variants: a policy trained on them against one trained on the source.

    .venv/bin/python tools/bench_policy.py manifests/tcdm40_pkda.yaml --tasks a,b,c \\
        [--out out/bench_variants] [--count 100] [--steps 2000] [--episodes 50] [--rows rows.jsonl] \\
        [--chunk 10] [--train-seed 0] [--variants YAML] [--time-in-state] \\
        [--action-steps N | --temporal-ensemble COEFF]

For each task (three tasks with different objects is the intended use):

1. the entry and its ``--count`` variants run (cached when ``tools/bench_variants.py`` ran them on
   the same ``--out``), and two state-only LeRobot datasets are written as ``pkda-datagen`` writes
   them (``keep: successes``): (a) the single source episode, (b) the source episode and the
   successful variants (``dataset_variants``, or ``dataset_variants<count>`` for a ``--count`` other
   than 100: each count keeps its own dataset and checkpoints; ``--variants '{execution_noise_rad:
   0.05}'`` sets further ``variants:`` settings, named by their digest, ``variants_1a2b3c``;
   ``--time-in-state`` exports both with the episode's time in ``observation.environment_state``,
   ``..._time``, and the environment observes it the same way);
2. ``lerobot-train`` trains an ACT policy on each (``--steps``, CPU, unmodified LeRobot; a small
   ACT, :data:`SMALL_ACT`), with the same settings for both;
3. ``lerobot-eval`` evaluates each checkpoint on ``--episodes`` randomized scenes of our environment
   (``--env.type=pkda``, the entry's ``variants:`` ranges, seeds from 1000: a random stream other
   than the variants'), and the success rates are printed side by side, each with its 95 %
   Wilson interval (50 scenes tell a rate only to about +-12 points).

Every command is printed before it runs; its log is in ``<out>/policy/<task>/``.  ``--rows`` appends
a JSON line per finished (task, condition, evaluation) and skips those there, so the run resumes in
parts.  Each evaluated episode's verdict is written by the environment (``--env.verdicts``), and the
table says how the failed ones failed: not grasped, lost after the grasp (dropped, slipped, ...),
or held but failing TSR.

The policy predicts chunks of ``--chunk`` actions (10 by default; another size trains its own
checkpoints, ``train_<condition>_chunk<N>``; so does ``--train-seed S``, ``..._seed<S>``, which
repeats the trainings to show how much a result moves with the training alone) and, by default,
plays each chunk whole before it runs again. ``--action-steps N`` plays only the first N of each
chunk (closer to closed loop), and ``--temporal-ensemble COEFF`` runs it every control step and plays
the average of the chunks' predictions for that step, weighted ``exp(-COEFF i)`` (ACT's temporal
ensembling).  These change only the evaluation: a checkpoint trained with the same ``--steps`` and
``--batch-size`` is reused.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import yaml  # noqa: E402
from bench_variants import variant_settings  # noqa: E402

from pkda_datagen.manifest import load_manifest  # noqa: E402

BIN = Path(sys.executable).parent
#: Variants generated per task by default.
DEFAULT_COUNT = 100
#: ACT's action chunk by default: the actions (control steps) the policy predicts at once.
CHUNK = 10
#: A small ACT for the CPU (4.3 M parameters instead of 40 M: about 0.13 s per batch of 32 here
#: instead of 1.5 s), the same for both conditions.
SMALL_ACT = (
    "--policy.dim_model=256",
    "--policy.dim_feedforward=1024",
    "--policy.n_encoder_layers=2",
    "--policy.n_vae_encoder_layers=2",
)


def _run(cmd: list[str], log: Path) -> float:
    """Run ``cmd`` with its output in ``log``; its wall seconds.  A failing command stops the bench."""
    print("  $ " + " ".join(cmd), flush=True)
    start = time.perf_counter()
    # the package next to this tool, also in lerobot-eval (which imports pkda_datagen.envs): its
    # artifact keys hold the code's digest, so another checkout would not find the stored ones
    # OpenBLAS on one thread: with torch's threads on the same two cores, its thread pool was seen
    # to livelock in lerobot-eval (pkda_datagen.envs limits it too, from this checkout on)
    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1"}
    with open(log, "w") as f:
        code = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if code != 0:
        tail = log.read_text()[-2000:]
        raise SystemExit(f"command failed (rc {code}), log {log}:\n{tail}")
    return time.perf_counter() - start


def _task_manifest(entry, out: Path, variants: dict, path: Path, timed: bool = False) -> None:
    """A one-entry manifest: the entry's own settings, the variant ranges, state-only export (the
    episode's time in the environment state when ``timed``)."""
    settings = entry.settings.model_dump(mode="json", exclude={"variants", "export"})
    settings["export"] = {
        "camera": False,
        "rerun": False,
        "keep": "successes",
        "time_in_environment_state": timed,
    }
    settings["variants"] = variants
    source = entry.source.model_dump(mode="json")
    doc = {
        "output": str(out),
        "defaults": settings,
        "entries": [{"id": entry.id, "source": source}],
    }
    path.write_text(yaml.safe_dump(doc, sort_keys=False))


def failure_counts(verdicts: list[dict]) -> Counter:
    """How the episodes ended: ``success``, ``not grasped``, the way the hold was lost after the
    grasp (``dropped``, ``slipped``, ...: the verdict's ``drop_cause``), or ``tsr`` (held, but the
    intentions do not match the demonstration's)."""
    out: Counter = Counter()
    for v in verdicts:
        if v["success"]:
            out["success"] += 1
        elif not v["sr_grasp"]:
            out["not grasped"] += 1
        elif not v["sr_follow"]:
            out[v["drop_cause"] or "not followed"] += 1
        else:
            out["tsr"] += 1
    return out


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % with the default ``z``), as fractions.

    50 scenes measure a rate only to about +-12 points at 30 % (19 to 44 %): the printed interval
    says how much of a difference between two policies one evaluation can show."""
    if n <= 0:
        raise ValueError("n must be positive")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be 0 to n ({n}), got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def _rate(row: dict) -> str:
    """``row``'s success rate with its 95 % Wilson interval, e.g. ``30.0% [19-44] of 50``."""
    n = row["eval_episodes"]
    lo, hi = wilson_interval(round(row["success_pct"] * n / 100), n)
    interval = f"[{100 * lo:.0f}-{100 * hi:.0f}]"
    return f"{row['success_pct']:5.1f}% {interval:<9} of {n:<3}"


def _trained(train_dir: Path, settings: dict) -> bool:
    """Whether ``train_dir`` holds a checkpoint trained with ``settings`` (this bench's marker)."""
    marker = train_dir / "pkda_bench.json"
    return (
        marker.exists()
        and json.loads(marker.read_text()) == settings
        and (train_dir / "checkpoints" / "last" / "pretrained_model").exists()
    )


def _train(task: str, condition: str, ds: Path, train_dir: Path, args, log: str) -> float:
    """``lerobot-train`` of the small ACT on ``ds`` into ``train_dir``; its wall seconds."""
    return _run(
        [
            str(BIN / "lerobot-train"),
            f"--dataset.repo_id=pkda/{task}_{condition}",
            f"--dataset.root={ds}",
            "--policy.type=act",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            f"--policy.chunk_size={args.chunk}",
            f"--policy.n_action_steps={args.chunk}",
            *SMALL_ACT,
            "--wandb.enable=false",
            f"--steps={args.steps}",
            f"--batch_size={args.batch_size}",
            "--num_workers=0",
            "--log_freq=500",
            f"--save_freq={args.steps}",
            f"--output_dir={train_dir}",
            f"--seed={args.train_seed}",
        ],
        train_dir.parent / f"{log}.log",
    )


def _condition_name(
    condition: str, count: int, override: dict | None = None, timed: bool = False
) -> str:
    """The name of a condition's dataset, checkpoints and rows: ``source``, ``variants`` (the default
    100) or ``variants<count>``, and a digest of the ``--variants`` settings when there are any
    (``variants300_1a2b3c``), so that runs with other variants keep their own; ``_time`` last for
    datasets with the time in the environment state (``--time-in-state``)."""
    name = condition
    if condition == "variants":
        name = "variants" if count == DEFAULT_COUNT else f"variants{count}"
        if override:
            digest = hashlib.sha1(json.dumps(override, sort_keys=True).encode()).hexdigest()
            name += f"_{digest[:6]}"
    return f"{name}_time" if timed else name


def _outcomes(row: dict) -> str:
    counts = row.get("outcomes") or {}
    return ", ".join(f"{k} {n}" for k, n in sorted(counts.items(), key=lambda kv: -kv[1]))


def _dataset(out: Path) -> Path:
    (found,) = [p for p in (out / "datasets").iterdir() if p.is_dir() and "." not in p.name]
    return found


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("manifest")
    parser.add_argument("--tasks", required=True, help="comma-separated entry ids")
    parser.add_argument("--out", default="out/bench_variants")
    parser.add_argument("--count", type=int, default=DEFAULT_COUNT, help="variants generated")
    parser.add_argument("--steps", type=int, default=2000, help="lerobot-train steps per policy")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--episodes", type=int, default=50, help="lerobot-eval scenes per policy")
    parser.add_argument("--rows", default="")
    parser.add_argument(
        "--time-in-state",
        action="store_true",
        help="export.time_in_environment_state: the episode's time in the policy's input",
    )
    parser.add_argument(
        "--variants",
        default="",
        help="YAML mapping of variants: settings for the generated variants (e.g. execution noise)",
    )
    parser.add_argument(
        "--chunk",
        type=int,
        default=CHUNK,
        help="ACT's chunk_size: control steps predicted at once (trained for)",
    )
    parser.add_argument(
        "--train-seed",
        type=int,
        default=0,
        help="lerobot-train's seed: another seed trains both policies again (a repeat of the bench)",
    )
    parser.add_argument(
        "--action-steps",
        type=int,
        default=None,
        help="actions played from each predicted chunk before the policy runs again (default all)",
    )
    parser.add_argument(
        "--temporal-ensemble",
        type=float,
        default=None,
        metavar="COEFF",
        help="evaluate with ACT's temporal ensembling (a chunk every step, averaged)",
    )
    args = parser.parse_args()
    if args.action_steps is None:
        args.action_steps = args.chunk
    if not 1 <= args.action_steps <= args.chunk:
        parser.error(f"--action-steps must be 1 to --chunk ({args.chunk})")
    if args.temporal_ensemble is not None:
        args.action_steps = 1  # ACT's ensembling runs the policy every step
        evaluation = f"ensemble {args.temporal_ensemble:g}"
    else:
        evaluation = (
            "chunks" if args.action_steps == args.chunk else f"{args.action_steps} of each chunk"
        )
    # a chunk size or a training seed other than the default trains its own checkpoints
    trained = "" if args.chunk == CHUNK else f"_chunk{args.chunk}"
    if trained:
        evaluation = f"chunk {args.chunk}, {evaluation}"
    if args.train_seed != 0:
        trained += f"_seed{args.train_seed}"
        evaluation = f"training seed {args.train_seed}, {evaluation}"

    override = yaml.safe_load(args.variants) if args.variants else {}
    if not isinstance(override, dict):
        parser.error(f"--variants must be a YAML mapping, got {args.variants!r}")
    manifest = load_manifest(args.manifest, output=args.out)
    entries = {e.id: e for e in manifest.entries if e.parent_id is None}
    tasks = args.tasks.split(",")
    unknown = [t for t in tasks if t not in entries]
    if unknown:
        parser.error(f"unknown tasks {unknown}")
    rows_path = Path(args.rows) if args.rows else None
    done = {}
    if rows_path and rows_path.exists():
        for line in rows_path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue
            done[(r["task"], r.get("name", r["condition"]), r.get("evaluation", "chunks"))] = r
    results = []
    out = Path(args.out).resolve()
    for task in tasks:
        entry = entries[task]
        work = out / "policy" / task
        work.mkdir(parents=True, exist_ok=True)
        variants = variant_settings(entry, {**override, "count": args.count}).model_dump(
            mode="json"
        )
        # Its own output, seeded with the task's artifacts from --out (bench_variants may hold
        # --out's lock meanwhile): the stages are cached, only the export runs.
        run_out = work / "run"
        for stored in (out / "work").glob(f"{task}*"):
            if stored.name == task or stored.name.startswith(f"{task}.v"):
                target = run_out / "work" / stored.name
                if not target.exists():
                    shutil.copytree(stored, target)
        m_path = work / "m.yaml"  # the variants' ranges: the environment's scenes too
        _task_manifest(entry, run_out, variants, m_path, args.time_in_state)
        datasets = {}
        for condition, count in (("source", 0), ("variants", args.count)):
            # its dataset's, checkpoints' and rows' name
            name = _condition_name(condition, count, override, args.time_in_state)
            if (task, name, evaluation) in done:
                continue
            ds = work / f"dataset_{name}"
            if not ds.exists():
                built_manifest = work / f"m_{name}.yaml"
                _task_manifest(
                    entry, run_out, {**variants, "count": count}, built_manifest, args.time_in_state
                )
                _run(
                    [str(BIN / "pkda-datagen"), str(built_manifest), "--no-progress"],
                    work / f"datagen_{name}.log",
                )
                shutil.copytree(_dataset(run_out), ds)
            datasets[condition, name] = ds
        for (condition, name), ds in datasets.items():
            info = json.loads((ds / "meta" / "info.json").read_text())
            episodes = int(info["total_episodes"])
            train_dir = work / f"train_{name}{trained}"
            trained_with = {
                "steps": args.steps,
                "batch_size": args.batch_size,
                "episodes": episodes,
            }
            train_s = 0.0
            if not _trained(train_dir, trained_with):
                shutil.rmtree(train_dir, ignore_errors=True)
                train_s = _train(task, condition, ds, train_dir, args, f"train_{name}{trained}")
                (train_dir / "pkda_bench.json").write_text(json.dumps(trained_with))
            label = (
                name
                if evaluation == "chunks"
                else f"{name}_{evaluation.replace(' ', '_').replace(',', '')}"
            )
            eval_dir = work / f"eval_{label}"
            shutil.rmtree(eval_dir, ignore_errors=True)
            eval_dir.mkdir(parents=True)
            verdicts_path = eval_dir / "verdicts.jsonl"
            played = [f"--policy.n_action_steps={args.action_steps}"]
            if args.temporal_ensemble is not None:
                played.append(f"--policy.temporal_ensemble_coeff={args.temporal_ensemble}")
            eval_s = _run(
                [
                    str(BIN / "lerobot-eval"),
                    f"--policy.path={train_dir}/checkpoints/last/pretrained_model",
                    "--policy.device=cpu",
                    *played,
                    "--env.type=pkda",
                    f"--env.task={task}",
                    f"--env.manifest={m_path}",
                    "--env.obs_type=state",
                    f"--env.verdicts={verdicts_path}",
                    "--env.discover_packages_path=pkda_datagen.envs",
                    f"--eval.n_episodes={args.episodes}",
                    f"--eval.batch_size={min(10, args.episodes)}",
                    "--seed=1000",
                    f"--output_dir={eval_dir}",
                ],
                work / f"eval_{label}.log",
            )
            overall = json.loads((eval_dir / "eval_info.json").read_text())["overall"]
            verdicts = [json.loads(t) for t in verdicts_path.read_text().splitlines()]
            row = {
                "task": task,
                "condition": condition,
                "name": name,
                "variants": args.count if condition == "variants" else 0,
                "variants_settings": override if condition == "variants" else {},
                "evaluation": evaluation,
                "train_episodes": episodes,
                "steps": args.steps,
                "eval_episodes": int(overall["n_episodes"]),
                "success_pct": float(overall["pc_success"]),
                # lerobot-eval may run more episodes than it counts (its last batch is full)
                "outcomes": dict(failure_counts(verdicts[: int(overall["n_episodes"])])),
                "train_s": train_s,
                "eval_s": eval_s,
            }
            print(json.dumps(row), flush=True)
            if rows_path:
                with open(rows_path, "a") as f:
                    f.write(json.dumps(row) + "\n")
            done[(task, name, evaluation)] = row
    print()
    print(f"evaluation: {evaluation}")
    print(f"{'task':<22} {'(a) source':>30} {'(b) variants':>30} {'b - a':>7}")
    for task in tasks:
        a = done.get((task, _condition_name("source", 0, None, args.time_in_state), evaluation))
        b = done.get(
            (
                task,
                _condition_name("variants", args.count, override, args.time_in_state),
                evaluation,
            )
        )
        if a is None or b is None:
            print(f"{task:<22} incomplete")
            continue
        results.append((a["success_pct"], b["success_pct"]))
        print(
            f"{task:<22} {_rate(a)} ({a['train_episodes']:>3} ep) "
            f"{_rate(b)} ({b['train_episodes']:>3} ep) "
            f"{b['success_pct'] - a['success_pct']:+6.1f}"
        )
        for name, row in (("(a)", a), ("(b)", b)):
            if row.get("outcomes"):
                print(f"{'':<22}   {name} {_outcomes(row)}")
    if results:
        mean_a = sum(r[0] for r in results) / len(results)
        mean_b = sum(r[1] for r in results) / len(results)
        print(f"{'mean':<22} {mean_a:29.1f}% {mean_b:29.1f}% {mean_b - mean_a:+6.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
