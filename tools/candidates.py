"""Save every judged candidate policy of one PKDA transfer, then replay them through planner variants.

    .venv/bin/python tools/candidates.py capture manifests/tcdm40_pkda.yaml toothbrush_lift [--hand allegro]
        [--adapt max_env_steps=20000] [--out out/candidates/toothbrush_lift_adroit.pt]
    .venv/bin/python tools/candidates.py causes out/candidates/*_adroit.pt [--each]
    .venv/bin/python tools/candidates.py trace out/candidates/duck_inspect1_adroit.pt -1 [--before 20]
        [--after 5] [--sim 'contact_solref=null'] [--object hulls=auto]
    .venv/bin/python tools/candidates.py er out/candidates/*_adroit.pt [--modes keep,blend,slow_blend]
    .venv/bin/python tools/candidates.py replay out/candidates/toothbrush_lift_adroit.pt
        [--plan rotation_offset=blend] [--plan blend_s=0.6,squeeze_gain=2] [--handover end] [--handover -5]
        [--sim impratio=20] [--object friction=[1.5,0.5,0.01]] [--hand-variant my_hand.yaml] [--each]

``capture`` runs the entry's full transfer (ContactAdapt training with the
whole-episode judge, camera off) and saves, for every candidate the judge
played, the policy (None: the zero residual), its hand-over step, the env steps
at which it was taken and its judged outcome, with the grasp-phase rank the
trainer selects on.  When no candidate was judged, it saves the policy training
returned instead, with the episode's verdict and the hand-over it was played
with (an empty grasp rank).  A training run costs minutes; replaying its candidates
costs about a second per candidate and planner mode.

``causes`` replays them with the manifest's planner and counts how each ended, with the grip's
margin in the 0.1 s before the hand-over (:class:`pkda_datagen.contacts.Grip`: how close the
hand's contacts are to sliding, and the angle between the thumb's push and the rest of the hand's),
and how steady the pinch was in the 0.3 s before it (:func:`pinch_before_handover`: the share of
steps with thumb and another fingertip on the object at once, and the fingertip contacts' changes
per second; a batted object shows a low share and many changes).

``er`` plays the last saved candidate (the one training returned) with each planner mode and
splits its Er at the hand-over: the mean before it (what the grasp phase turned the object), the
angle at it (the rotation offset the planner starts from) and the mean after it (the offset the
mode keeps, plus what the object turned in the hand), with the mode's verdict; it tells a grasp
that flipped the object from one that let it turn in the hand later.

``replay`` rebuilds the same entry (hand and adapt overrides from the file),
plays every saved candidate with the manifest's planner settings and with each
``--plan KEY=VALUE,...`` variant (validated as the manifest's ``plan:``) and
each ``--handover`` variant (``end``: hand over at the end of the grasp phase,
the paper's choice; a signed step count: that many control steps after the
saved hand-over, clipped to the grasp phase) and each ``--sim`` / ``--object``
physics variant (the manifest's ``sim:`` / ``object:``; the scene is rebuilt and
the saved policies act closed loop in it), and prints per variant how many
candidates transfer (SR Grasp and TSR) and follow, and which one the trainer would have returned: the first that follows
(training stops there), else the best by the trainer's rank.  Later candidates
that training would have produced had it run on are not known, so a variant that
turns a failing task into a success can show it; one that should stop training
earlier shows its first success.  Each variant also counts how the grasped
candidates lost their hold (``Verdict.drop_cause``).  Replays use the code checked out now; the
file records the commit it was captured on, and the unchanged baseline row
checks that they agree.
"""

from __future__ import annotations

import argparse
import copy
import os
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault(
    "MENAGERIE_ROOT", str(Path(__file__).resolve().parents[2] / "shared" / "menagerie")
)
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import torch  # noqa: E402
from entry_overrides import OverrideError, override_entry, parse_pairs  # noqa: E402

from pkda_datagen import pipeline  # noqa: E402
from pkda_datagen.adapt.candidate import FinalOutcome  # noqa: E402
from pkda_datagen.adapt.player import EpisodePlayer, rotation_offset_modes  # noqa: E402
from pkda_datagen.manifest import Entry, load_manifest  # noqa: E402
from pkda_datagen.metrics import slip_in_wrist_m  # noqa: E402
from pkda_datagen.plan import PlannerSettings  # noqa: E402
from pkda_datagen.poses import quat_geodesic_rad  # noqa: E402
from pkda_datagen.records import Proposal  # noqa: E402


@dataclass
class SavedCandidate:
    """One judged candidate of a training run."""

    policy: object | None  # SB3 ActorCriticPolicy (a copy), None for the zero residual
    handover: (
        int | None
    )  # None: no valid hand-over, the judge hands over at the end of the grasp phase
    env_steps: int
    outcome: FinalOutcome
    grasp_rank: (
        tuple  # Evaluation.rank() without the judged part: reached, touched, hand-over, return
    )


def _entry(manifest: str, entry_id: str, hand: str, adapt: dict) -> Entry:
    entries = load_manifest(manifest).entries
    found = [e for e in entries if e.id == entry_id]
    if not found:
        raise SystemExit(
            f"candidates: no entry {entry_id!r} in {manifest}; entries: {', '.join(e.id for e in entries)}"
        )
    entry = override_entry(found[0], hand=hand, adapt=adapt)
    settings = entry.settings.model_copy(
        update={
            "pipeline": "pkda",
            "export": entry.settings.export.model_copy(update={"camera": False}),
        }
    )
    return replace(entry, settings=settings)


def _policy_copy(model) -> object:
    """The acting part of an SB3 model (its policy network), without the optimizer state."""
    policy = copy.deepcopy(model.policy)
    policy.optimizer = None
    return policy


def _commit() -> str:
    root = Path(__file__).resolve().parents[1]
    try:
        out = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        )
        return out.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def _verdict_fields(v) -> dict:
    return {
        "sr_grasp": bool(v.sr_grasp),
        "tsr": bool(v.tsr_success),
        "sr_follow": bool(v.sr_follow),
        "dtw": float(v.dtw_distance),
        "ep_m": float(v.ep_m),
        "er_deg": float(v.er_deg),
        "drop_cause": v.drop_cause,
        "drop_time_s": float(v.drop_time_s),
    }


def capture(args) -> int:
    entry = _entry(args.manifest, args.entry, args.hand, args.adapt)
    out = Path(args.out or f"out/candidates/{entry.id}_{Path(entry.settings.hand).stem}.pt")
    out.parent.mkdir(parents=True, exist_ok=True)
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    candidates: list[SavedCandidate] = []

    def on_judged(policy, ev, outcome: FinalOutcome) -> None:
        grasp_rank = ev.grasp_rank()
        candidates.append(
            SavedCandidate(
                None if policy is None else _policy_copy(policy),
                ev.handover,
                0 if policy is None else int(policy.num_timesteps),
                outcome,
                tuple(grasp_rank),
            )
        )
        print(
            f"  candidate {len(candidates) - 1:3d} at {candidates[-1].env_steps:7d} env steps: {_outcome_text(outcome)}",
            flush=True,
        )

    start = time.perf_counter()
    episode, grasp = pipeline.transfer_stage_with_grasp(
        entry, demo, proposal, scene, on_judged=on_judged
    )
    seconds = time.perf_counter() - start
    verdict = pipeline.judge_stage(entry, demo, episode)
    if not candidates and grasp.model is not None:
        # no candidate was worth judging, so on_judged never ran: save the policy training returned,
        # with the episode's own verdict, so that trace / er / replay can play it too
        candidates.append(
            SavedCandidate(
                _policy_copy(grasp.model),
                int(grasp.grasp_end_step),
                int(grasp.env_steps),
                FinalOutcome.of(verdict, grasp.rotation_offset),
                (),
            )
        )
        print(
            f"  no candidate judged: saved the returned policy as candidate 0 ({_outcome_text(candidates[0].outcome)})"
        )
    torch.save(
        {
            "manifest": args.manifest,
            "entry": entry.id,
            "hand": args.hand,
            "adapt": args.adapt,
            "commit": _commit(),
            "candidates": [vars(c) for c in candidates],
            "seconds": seconds,
            "env_steps": grasp.env_steps,
            "stopped_by": grasp.stopped_by,
            "rotation_offset": grasp.rotation_offset,
            "verdict": _verdict_fields(verdict),
        },
        out,
    )
    print(
        f"{entry.id} ({entry.settings.hand}): {len(candidates)} saved candidates, {grasp.env_steps} env steps, "
        f"{seconds:.0f} s, stopped by {grasp.stopped_by}; result {_fields_text(_verdict_fields(verdict))} "
        f"({grasp.rotation_offset}) -> {out}"
    )
    return 0


def _outcome_text(o: FinalOutcome) -> str:
    yn = lambda v: "yes" if v else "no"  # noqa: E731
    return f"grasp+tsr {yn(o.grasped_tsr)}, follow {yn(o.sr_follow)} ({o.rotation_offset})"


def _fields_text(f: dict) -> str:
    yn = lambda v: "yes" if v else "no"  # noqa: E731
    return (
        f"grasp {yn(f['sr_grasp'])} tsr {yn(f['tsr'])} follow {yn(f['sr_follow'])} DTW {f['dtw']:.2f} "
        f"Ep {f['ep_m']:.3f} m Er {f['er_deg']:.1f} deg"
    )


def _returned(results: list[tuple[SavedCandidate, FinalOutcome, dict]]) -> int:
    """Index the trainer would return: the first that follows, else the best rank (the earliest on a tie)."""
    best, best_rank = 0, None
    for i, (c, o, _) in enumerate(results):
        rank = (*o.rank(), *c.grasp_rank)
        if o.success:
            return i
        if best_rank is None or rank > best_rank:
            best, best_rank = i, rank
    return best


def _handover_variant(text: str):
    """``end`` or a signed step offset -> a function (saved hand-over, grasp end) -> the hand-over to play."""
    if text == "end":
        return lambda _saved, g: g
    try:
        shift = int(text)
    except ValueError:
        raise OverrideError(
            f"--handover {text!r}: expected 'end' or a signed number of control steps, e.g. -5"
        ) from None
    return lambda saved, g: min(g, (g if saved is None else saved) + shift)


def replay(args) -> int:
    saved = torch.load(args.file, weights_only=False)
    entry = _entry(saved["manifest"], saved["entry"], saved["hand"], saved["adapt"])
    variants = [("manifest", None, None, None)]
    for text in args.plan:
        variants.append(
            (
                text,
                override_entry(entry, plan=parse_pairs(text, "--plan")).settings.plan,
                None,
                None,
            )
        )
    for text in args.handover:
        variants.append((f"hand-over {text}", None, _handover_variant(text), None))
    for flag, texts in (("sim", args.sim), ("obj", args.object)):
        for text in texts:
            variants.append(
                (
                    f"{flag} {text}",
                    None,
                    None,
                    override_entry(entry, **{flag: parse_pairs(text, f"--{flag}")}),
                )
            )
    for hand in args.hand_variant:
        variants.append((f"hand {Path(hand).name}", None, None, override_entry(entry, hand=hand)))
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)

    def player_for(e):
        scene = pipeline.scene_for(e, demo)
        built = EpisodePlayer.build(
            e.settings, demo, proposal, scene, pipeline.primary_in_scene_order(proposal, scene)
        )
        if built.task is None:
            raise SystemExit(
                f"candidates: {e.id} has no pre-grasp on the current code; nothing to replay"
            )
        return built

    base_player = player_for(entry)
    cands = [SavedCandidate(**fields) for fields in saved["candidates"]]
    print(
        f"{entry.id} ({entry.settings.hand}), captured on {saved['commit']}, replayed on {_commit()}: "
        f"{len(cands)} candidates; the captured run: {_fields_text(saved['verdict'])} ({saved['rotation_offset']})"
    )
    print(f"{'variant':<40} {'transfer':>8} {'follow':>6}  returned")
    g = int(base_player.cfg.end_step)
    for name, plan, move, variant_entry in variants:
        start = time.perf_counter()
        player = base_player if variant_entry is None else player_for(variant_entry)
        results = []
        for c in cands:
            handover = c.handover if move is None else move(c.handover, g)
            outcome, v = player.judged_with_verdict(c.policy, handover, plan=plan)
            results.append((c, outcome, _verdict_fields(v)))
            if args.each:
                print(
                    f"  {len(results) - 1:3d} {c.env_steps:7d} steps, hand-over {handover}: {_outcome_text(outcome)}, "
                    f"{_fields_text(results[-1][2])}"
                )
        if not results:
            print(f"{name[:40]:<40} no judged candidates")
            continue
        i = _returned(results)
        c, o, f = results[i]
        n_ok = sum(o.grasped_tsr for _, o, _ in results)
        n_follow = sum(o.success for _, o, _ in results)
        causes = Counter(r[2]["drop_cause"] or "held" for r in results if r[2]["sr_grasp"])
        print(
            f"{name[:40]:<40} {n_ok:>4}/{len(results):<3} {n_follow:>6}  #{i} at {c.env_steps} steps: "
            f"{_fields_text(f)} ({o.rotation_offset}); {time.perf_counter() - start:.0f} s; grasped: "
            + (", ".join(f"{k} {n}" for k, n in causes.most_common()) or "none")
        )
    return 0


HANDOVER_WINDOW_S = (
    0.1  # a hold lost this soon after the hand-over is counted as lost *at* the hand-over
)


def hold_cause(episode, verdict, handover: int) -> str:
    """One category for how a played candidate ended, for the failure-cause table.

    ``held`` (SR Follow), ``not grasped`` (no SR Grasp), ``diverged``, ``fell off the table``, or
    where the hold was lost relative to the hand-over to the Wrist Trajectory Planner: ``lost
    before the hand-over`` (in the grasp phase), ``lost at the hand-over`` (within
    HANDOVER_WINDOW_S), ``slipped in the hand`` or ``lost during planning`` (later), the last three
    split by whether the thumb and another finger touched the object at the hand-over.
    """
    if verdict.sr_follow:
        return "held"
    if not verdict.sr_grasp:
        return "not grasped"
    if verdict.drop_cause in ("diverged", "fell_off_table"):
        return verdict.drop_cause.replace("_", " ")
    t_handover = float(episode.time_s[min(handover, episode.num_steps - 1)])
    if verdict.drop_time_s < t_handover:
        return "lost before the hand-over"
    tips = episode.fingertip_contact[min(handover, episode.num_steps - 1)]
    grip = "thumb + finger" if tips[0] and tips[1:].any() else "weak grip"
    if verdict.drop_time_s <= t_handover + HANDOVER_WINDOW_S:
        return f"lost at the hand-over ({grip})"
    if verdict.drop_cause == "slipped":
        return f"slipped in the hand ({grip})"
    return f"lost during planning ({grip})"


def grip_before_handover(episode, handover: int) -> tuple[float, float]:
    """The grip's margin (:class:`pkda_datagen.contacts.Grip`) over the HANDOVER_WINDOW_S up to the
    hand-over: the median friction-cone use and opposition angle (NaN when the hand did not touch)."""
    window = _steps_up_to_handover(episode, handover, HANDOVER_WINDOW_S)
    use = np.asarray(episode.grip_friction_use, float)[window]
    opp = np.asarray(episode.grip_opposition_deg, float)[window]
    return _nan_median(use), _nan_median(opp)


def _steps_up_to_handover(episode, handover: int, seconds: float) -> slice:
    """The control steps of the last ``seconds`` up to and with the hand-over (clipped to the
    episode)."""
    h = min(handover, episode.num_steps - 1)
    return slice(max(0, h - int(round(seconds * float(episode.control_rate_hz)))), h + 1)


PINCH_WINDOW_S = 0.3  # how far back from the hand-over the pinch is read


def pinch_before_handover(episode, handover: int) -> tuple[float, float]:
    """How steadily the fingertips held the object over the PINCH_WINDOW_S up to the hand-over.

    Returns the share of those control steps in which the thumb's fingertip link and at least one
    other fingertip link touch the object at once (a pinch), and how often a fingertip link's
    contact comes or goes, per second.  A grasp that carries the object in a steady pinch scores
    near 1 and 0; one that bats it between single fingers (contacts that flicker from step to
    step, one finger at a time) scores low and high.
    """
    tips = np.asarray(episode.fingertip_contact, bool)[
        _steps_up_to_handover(episode, handover, PINCH_WINDOW_S)
    ]
    pinch = tips[:, 0] & tips[:, 1:].any(axis=1)
    changes = int(np.sum(tips[1:] != tips[:-1]))
    seconds = max(len(tips) - 1, 1) / float(episode.control_rate_hz)
    return float(pinch.mean()), changes / seconds


def _nan_median(values: np.ndarray) -> float:
    """The median of the finite values, NaN when there are none."""
    finite = np.asarray(values, float)
    finite = finite[np.isfinite(finite)]
    return float(np.median(finite)) if finite.size else float("nan")


def _saved_player(saved: dict, sim: str = "", obj: str = "") -> tuple[Entry, EpisodePlayer]:
    """The entry a capture file was made from (with ``--sim`` / ``--object`` overrides), and its
    episode player on the current code."""
    return entry_player(saved["manifest"], saved["entry"], saved["hand"], saved["adapt"], sim, obj)


def manifest_tasks(
    description: str, argv: list[str] | None
) -> tuple[argparse.Namespace, list[str]]:
    """The ``MANIFEST --tasks a,b [--hand H]`` command line of the per-entry diagnostics
    (``approach_touch.py``, ``planned_penetration.py``): the arguments and the entry ids asked
    for; an id the manifest lacks stops with the manifest's entries listed."""
    parser = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("manifest")
    parser.add_argument("--tasks", required=True, help="comma-separated entry ids")
    parser.add_argument("--hand", default="", help="override every entry's hand")
    args = parser.parse_args(argv)
    entries = [e.id for e in load_manifest(args.manifest).entries]
    wanted = [t for t in args.tasks.split(",") if t]
    unknown = [t for t in wanted if t not in entries]
    if unknown:
        parser.error(f"no entries {unknown} in {args.manifest}; entries: {', '.join(entries)}")
    return args, wanted


def entry_stages(
    manifest: str, entry_id: str, hand: str, adapt: dict, sim: str = "", obj: str = ""
) -> tuple[Entry, Proposal, EpisodePlayer]:
    """A manifest entry as the full transfer plays it (camera off; hand, adapt, ``--sim`` and
    ``--object`` overrides), its proposal and its episode player on the current code."""
    entry = _entry(manifest, entry_id, hand, adapt)
    if sim or obj:
        entry = override_entry(
            entry,
            sim=parse_pairs(sim, "--sim") if sim else None,
            obj=parse_pairs(obj, "--object") if obj else None,
        )
    demo = pipeline.source_stage(entry)
    proposal = pipeline.propose_stage(entry, demo)
    scene = pipeline.scene_for(entry, demo)
    player = EpisodePlayer.build(
        entry.settings, demo, proposal, scene, pipeline.primary_in_scene_order(proposal, scene)
    )
    return entry, proposal, player


def entry_player(
    manifest: str, entry_id: str, hand: str, adapt: dict, sim: str = "", obj: str = ""
) -> tuple[Entry, EpisodePlayer]:
    """:func:`entry_stages` without the proposal."""
    entry, _, player = entry_stages(manifest, entry_id, hand, adapt, sim, obj)
    return entry, player


def causes(args) -> int:
    """Replay every saved candidate of each file (the manifest's planner) and count :func:`hold_cause`,
    with the grip's margin before the hand-over per cause."""
    total: Counter = Counter()
    margins: dict[str, list[tuple[float, float]]] = {}
    for path in args.files:
        saved = torch.load(path, weights_only=False)
        entry, player = _saved_player(saved)
        if player.task is None:
            print(f"{entry.id}: no pre-grasp on the current code")
            continue
        mine: Counter = Counter()
        for k, fields in enumerate(saved["candidates"]):
            c = SavedCandidate(**fields)
            _, verdict, episode = player.judged_episode(c.policy, c.handover)
            handover = c.handover if c.handover is not None else player.cfg.end_step
            cause = hold_cause(episode, verdict, handover)
            mine[cause] += 1
            margin = grip_before_handover(episode, handover) + pinch_before_handover(
                episode, handover
            )
            margins.setdefault(cause, []).append(margin)
            if args.each:
                print(
                    f"  {entry.id} #{k} hand-over {handover}: {cause}; before it friction use "
                    f"{margin[0]:.2f}, opposition {margin[1]:.0f} deg, pinch {margin[2]:.2f}, "
                    f"contact changes {margin[3]:.0f}/s"
                )
        total.update(mine)
        print(
            f"{entry.id} ({len(saved['candidates'])} candidates): "
            + ", ".join(f"{k} {n}" for k, n in mine.most_common()),
            flush=True,
        )
    n = sum(total.values())
    print(
        f"\n{'how the candidate ended':<40} {'count':>5} {'share':>6}  "
        f"before the hand-over (medians): friction use, opposition deg; pinch share, contact "
        "changes/s"
    )
    for cause, count in total.most_common():
        use, opp, pinch, changes = (np.array(col) for col in zip(*margins[cause]))
        at_edge = int(np.sum(use >= 0.95))
        print(
            f"{cause:<40} {count:>5} {100.0 * count / max(n, 1):5.1f}%  "
            f"{_nan_median(use):.2f} ({at_edge} at >= 0.95), {_nan_median(opp):.0f}; "
            f"{_nan_median(pinch):.2f}, {_nan_median(changes):.0f}"
        )
    return 0


def trace(args) -> int:
    """Play one saved candidate (the manifest's planner) and print its hold step by step around the
    hand-over: contacts, normal forces, the grip's margin and the judge's slip in the wrist frame
    (:func:`~pkda_datagen.metrics.slip_in_wrist_m`)."""
    saved = torch.load(args.file, weights_only=False)
    entry, player = _saved_player(saved, args.sim, args.object)
    if player.task is None:
        raise SystemExit(f"candidates: {entry.id} has no pre-grasp on the current code")
    c = SavedCandidate(**saved["candidates"][args.index])
    _, verdict, ep = player.judged_episode(c.policy, c.handover)
    handover = c.handover if c.handover is not None else player.cfg.end_step
    print(
        f"{entry.id} candidate {args.index} ({c.env_steps} env steps), hand-over at step {handover}, "
        f"{_fields_text(_verdict_fields(verdict))}; hold lost ({verdict.drop_cause or '-'}) at "
        f"{verdict.drop_time_s:.2f} s"
    )
    fingers = " ".join(f[:2] for f in ep.finger_names)
    print(
        f"step    t s  obj dz m  slip mm  Er deg  turn deg  contact {fingers}  normal force N   use"
        "  opp deg"
    )
    lo, hi = max(1, handover - args.before), min(ep.num_steps, handover + args.after + 1)
    slip = slip_in_wrist_m(ep, lo)  # the judge's slip, from the first printed step
    z0 = float(ep.object_pos_world[0, 2])
    er_deg = np.degrees(quat_geodesic_rad(ep.object_quat_wxyz, ep.ref_object_quat_wxyz))
    turn_deg = np.degrees(  # the object's own turn since the episode's first step
        quat_geodesic_rad(
            ep.object_quat_wxyz, np.broadcast_to(ep.object_quat_wxyz[0], (ep.num_steps, 4))
        )
    )
    for s in range(lo, hi):
        slip_mm = float("nan") if slip is None else 1000.0 * float(slip[s])
        contact = "".join("x" if v else "." for v in ep.fingertip_contact[s])
        forces = " ".join(f"{f:4.1f}" for f in ep.fingertip_force_n[s])
        mark = "  <- hand-over" if s == handover else ""
        print(
            f"{s:4d} {ep.time_s[s]:6.2f} {ep.object_pos_world[s, 2] - z0:9.3f} {slip_mm:8.1f} "
            f"{er_deg[s]:7.1f} {turn_deg[s]:9.1f}  "
            f"{contact:<{len(fingers)}}  {forces}  {ep.grip_friction_use[s]:5.2f} "
            f"{ep.grip_opposition_deg[s]:6.0f}{mark}"
        )
    return 0


def er_split(args) -> int:
    """Where the returned candidate's Er comes from, per planner mode (see the module docstring)."""
    asked = [m.strip() for m in args.modes.split(",") if m.strip()]
    if asked:
        try:  # the planner's own check of mode names, before any file is loaded
            planner = PlannerSettings()
            for mode in asked:
                planner.in_mode(mode)
        except ValueError as exc:
            raise OverrideError(f"--modes: {exc}") from exc
    print("entry                 mode        Er deg: all  before h/o  at h/o  after h/o   verdict")
    for path in args.files:
        saved = torch.load(path, weights_only=False)
        entry, player = _saved_player(saved)
        if player.task is None:
            raise SystemExit(f"candidates: {entry.id} has no pre-grasp on the current code")
        c = SavedCandidate(**saved["candidates"][-1])
        handover = c.handover if c.handover is not None else player.cfg.end_step
        plan = player.settings.plan
        for mode in asked or rotation_offset_modes(plan):
            one_mode = plan.in_mode(mode)
            _, v, ep = player.judged_episode(c.policy, c.handover, one_mode)
            er = np.degrees(quat_geodesic_rad(ep.object_quat_wxyz, ep.ref_object_quat_wxyz))
            print(
                f"{entry.id:21s} {mode:11s} {np.nanmean(er):8.1f} {np.nanmean(er[:handover]):11.1f} "
                f"{er[handover]:7.1f} {np.nanmean(er[handover:]):10.1f}   "
                f"{_fields_text(_verdict_fields(v))}"
            )
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    cap = sub.add_parser("capture", help="train one entry and save its judged candidates")
    cap.add_argument("manifest")
    cap.add_argument("entry")
    cap.add_argument(
        "--hand", default="", help="override the entry's hand (name or hands/*.yaml path)"
    )
    cap.add_argument(
        "--adapt", default="", help="override adapt settings, e.g. max_env_steps=20000"
    )
    cap.add_argument(
        "--out", default="", help="where to save (default out/candidates/ENTRY_HAND.pt)"
    )
    rep = sub.add_parser("replay", help="replay saved candidates through planner variants")
    rep.add_argument("file")
    rep.add_argument(
        "--plan", action="append", default=[], help="a planner variant, KEY=VALUE,... (repeatable)"
    )
    rep.add_argument(
        "--handover",
        action="append",
        default=[],
        help="a hand-over variant: 'end' or a step offset from the saved one, e.g. -5 (repeatable)",
    )
    rep.add_argument(
        "--sim",
        action="append",
        default=[],
        help="a physics variant of sim:, KEY=VALUE,... (repeatable)",
    )
    rep.add_argument(
        "--object",
        action="append",
        default=[],
        help="a physics variant of object:, KEY=VALUE,... (repeatable)",
    )
    cau = sub.add_parser("causes", help="count how every saved candidate lost (or kept) its hold")
    cau.add_argument("files", nargs="+")
    cau.add_argument(
        "--each", action="store_true", help="print every candidate's cause and grip margin"
    )
    ers = sub.add_parser("er", help="split the returned candidate's Er at its hand-over, per mode")
    ers.add_argument("files", nargs="+")
    ers.add_argument(
        "--modes",
        default="",
        help="planner modes to play, a,b,... (default: the entry's judged modes)",
    )
    tra = sub.add_parser("trace", help="one candidate's hold step by step around its hand-over")
    tra.add_argument("file")
    tra.add_argument("index", type=int, help="which saved candidate (negative: from the end)")
    tra.add_argument("--before", type=int, default=20, help="control steps before the hand-over")
    tra.add_argument("--after", type=int, default=5, help="control steps after it")
    tra.add_argument("--sim", default="", help="sim overrides, e.g. 'contact_solref=null'")
    tra.add_argument("--object", default="", help="object overrides, e.g. 'hulls=auto'")
    rep.add_argument(
        "--hand-variant",
        action="append",
        default=[],
        help="another hand YAML to replay in (e.g. other finger gains; repeatable)",
    )
    rep.add_argument("--each", action="store_true", help="print every candidate's outcome")
    args = parser.parse_args(argv)
    try:
        if args.command == "capture":
            args.adapt = parse_pairs(args.adapt, "--adapt")
            return capture(args)
        if args.command == "causes":
            return causes(args)
        if args.command == "trace":
            return trace(args)
        if args.command == "er":
            return er_split(args)
        return replay(args)
    except OverrideError as exc:
        print(f"candidates: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
