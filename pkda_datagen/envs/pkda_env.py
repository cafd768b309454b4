"""A gymnasium environment of one manifest entry, for evaluating policies trained on our datasets.

    import gymnasium as gym
    import pkda_datagen.envs  # registers gym_pkda/Entry-v0
    env = gym.make("gym_pkda/Entry-v0", manifest="manifests/quickstart.yaml", entry="mug_drink3")
    obs, info = env.reset(seed=1000)

Each ``reset(seed)`` draws a scene from the entry's ``variants:`` ranges (object start pose, mass,
friction, hand start, gains: :func:`pkda_datagen.variants.settings.draw_variant` with the env's
generator), moves the entry's demonstration with it and re-proposes the approach, as a variant
entry is made (:mod:`pkda_datagen.variants.stages`).  ``reset(options={"variant": {...}})`` plays
given parameters instead (``{}``: the source scene itself).

- observation: ``agent_pos`` the hand's joint positions (the dataset's ``observation.state``),
  ``environment_state`` the object pose ``[x, y, z, qw, qx, qy, qz]``, then the episode's time (s)
  with the entry's ``export.time_in_environment_state`` (``observation.environment_state``), and
  with ``obs_type="pixels_agent_pos"`` ``pixels``: a frame per camera of the entry's
  ``export.cameras`` (``observation.images.<camera>``), the fixed ones aimed at the moved
  demonstration's workspace;
- action: the absolute actuator targets (the dataset's ``action``), held for one control period;
- the episode lasts the demonstration (truncated), or ends early when the simulation diverges
  (the object launched faster than ``sim.divergence_object_speed_m_s`` included) or the object
  leaves the table, below it or past its edge out of reach (terminated;
  :func:`pkda_datagen.rollout.step_and_check`, as in a judged rollout);
- ``info["is_success"]``: at the last step, the entry's judge (SR Grasp, SR Follow and TSR) on the
  played episode against the moved reference; False before.

``verdicts="FILE.jsonl"`` appends one JSON line per finished episode: the reset's seed, the scene's
parameters and the judge's verdict (SR Grasp, SR Follow, TSR, how the hold was lost and when, Ep,
Er, the failure reasons).  ``lerobot-eval`` keeps only the success of each episode; this line says
why a policy's episode failed (``--env.verdicts=FILE`` in :class:`PkdaEnvConfig`).

The entry's ``source`` and ``propose`` artifacts (and ``grasp``, for when the hand offset fades out)
must be in the manifest's output: run ``pkda-datagen MANIFEST --only ENTRY`` first.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from pkda_datagen import artifacts as art
from pkda_datagen.errors import PkdaError
from pkda_datagen.export.cameras import CameraRig
from pkda_datagen.export.features import environment_state, environment_state_names
from pkda_datagen.manifest import load_manifest
from pkda_datagen.metrics import judge
from pkda_datagen.records import Verdict
from pkda_datagen.rollout import (
    EpisodeRecorder,
    start_data,
    step_and_check,
    substeps_for,
)
from pkda_datagen.variants.settings import VariantParams, draw_variant

OBS_TYPES = ("state", "pixels_agent_pos")


class EnvError(PkdaError):
    """The environment cannot be built: unknown entry, or its artifacts are not stored."""


def find_entry(manifest_path: str | Path, entry_id: str, output: str | Path | None = None):
    """The manifest and its (non-variant) entry ``entry_id``; an :class:`EnvError` lists the ids."""
    manifest = load_manifest(manifest_path, output)
    entries = {e.id: e for e in manifest.entries if e.parent_id is None}
    if entry_id not in entries:
        raise EnvError(
            f"manifest {manifest_path} has no entry {entry_id!r}; entries: {', '.join(entries)}"
        )
    return manifest, entries[entry_id]


def _one_blas_thread():
    """A context in which numpy's BLAS runs on one thread.  The scene of a reset and the judge do
    small matrix products; in a process whose cores torch's threads also spin on (lerobot-eval),
    OpenBLAS's thread pool was seen to livelock in one of them for half an hour."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


class PkdaEnv(gym.Env):
    """One manifest entry as a gymnasium environment (see the module docstring)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        manifest: str,
        entry: str,
        obs_type: str = "state",
        output: str | None = None,
        render_mode: str | None = "rgb_array",
        verdicts: str | None = None,
    ) -> None:
        from pkda_datagen.stage_keys import stage_keys

        if obs_type not in OBS_TYPES:
            raise EnvError(f"obs_type {obs_type!r} is not one of {', '.join(OBS_TYPES)}")
        self.obs_type, self.render_mode = obs_type, render_mode
        self.verdicts_path = Path(verdicts) if verdicts else None
        self._seed: int | None = None
        self.manifest, self.entry = find_entry(manifest, entry, output)
        store, keys = art.EntryStore(self.manifest.output, entry), stage_keys(self.entry)
        missing = [s for s in ("source", "propose") if not store.has(s, keys[s])]
        if missing:
            raise EnvError(
                f"entry {entry!r} has no stored {' and '.join(missing)} artifact in "
                f"{self.manifest.output} for its current settings; run "
                f"`pkda-datagen {manifest} --only {entry}` first"
            )
        self.demo = art.demo_from_bytes(store.read("source"))
        self.proposal = art.proposal_from_bytes(store.read("propose"))
        self.grasp = (
            art.grasp_from_bytes(store.read("grasp"), load_policy=False)
            if store.has("grasp", keys["transfer"])
            else None
        )
        settings = self.entry.settings
        self.with_time = settings.export.time_in_environment_state  # as the dataset's
        self.cameras = settings.export.camera_list(settings.sim) if obs_type != "state" else ()
        self._reset_scene(VariantParams(index=-1))
        model = self.scene.model
        self.metadata = {**self.metadata, "render_fps": int(round(self.rate_hz))}
        low, high = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
        self.action_space = gym.spaces.Box(low.astype(np.float32), high.astype(np.float32))
        spaces: dict[str, gym.Space] = {
            "agent_pos": gym.spaces.Box(
                -np.inf, np.inf, (len(self.scene.joint_names),), np.float32
            ),
            "environment_state": gym.spaces.Box(
                -np.inf, np.inf, (len(environment_state_names(self.with_time)),), np.float32
            ),
        }
        if self.cameras:
            spaces["pixels"] = gym.spaces.Dict(
                {
                    c.name: gym.spaces.Box(0, 255, (c.height, c.width, 3), np.uint8)
                    for c in self.cameras
                }
            )
        self.observation_space = gym.spaces.Dict(spaces)

    # --- the scene of one episode ------------------------------------------------------------
    def _reset_scene(self, params: VariantParams) -> None:
        from pkda_datagen.pipeline import primary_in_scene_order
        from pkda_datagen.variants.stages import variant_inputs

        _, demo, proposal, self.scene = variant_inputs(
            self.entry, params, self.demo, self.proposal, self.grasp
        )
        self.variant, self.variant_demo = params, demo
        self.rate_hz = proposal.control_rate_hz
        self.num_steps = int(proposal.a_primary.shape[0])
        self._max_episode_steps = self.num_steps  # lerobot-eval reads it for its rollout length
        a0 = primary_in_scene_order(proposal, self.scene)[0]
        self.data = start_data(
            self.scene,
            demo,
            proposal.q_control[0],
            proposal.qd_control[0],
            a0,
            proposal.joint_names,
        )
        sim = self.entry.settings.sim
        self.recorder = EpisodeRecorder(self.scene, demo, self.num_steps, self.rate_hz, sim)
        self.substeps = substeps_for(self.scene, self.rate_hz)
        self.step_index = 0
        self.verdict: Verdict | None = None
        self.recorder.record(self.data, 0)
        self._views: CameraRig | None = None

    def _observe(self) -> dict[str, Any]:
        scene, data = self.scene, self.data
        oq = scene.object_qpos_adr
        obs: dict[str, Any] = {
            "agent_pos": data.qpos[scene.hand_qpos_adr].astype(np.float32),
            "environment_state": environment_state(
                data.qpos[oq : oq + 3],
                data.qpos[oq + 3 : oq + 7],
                np.array([self.step_index / self.rate_hz]) if self.with_time else None,
            )[0],
        }
        if self.cameras:
            obs["pixels"] = self._render_cameras()
        return obs

    def _render_cameras(self) -> dict[str, np.ndarray]:
        """A frame per camera: the entry's cameras with ``pixels``, else the default first view
        (for ``render()``); the fixed ones aimed at the moved demonstration's workspace."""
        if self._views is None:
            from pkda_datagen.manifest import ExportSettings

            cams = self.cameras or ExportSettings().camera_list(self.entry.settings.sim)[:1]
            demo = self.variant_demo
            points = np.concatenate([demo.object_pos_world, demo.fingertips_world.reshape(-1, 3)])
            self._views = CameraRig.aimed_at(self.scene.model, self.scene.object_body, cams, points)
        return self._views.render(self.data)

    def _info(self) -> dict[str, Any]:
        v = self.verdict
        return {
            "is_success": bool(v is not None and v.success),
            "sr_grasp": bool(v is not None and v.sr_grasp),
            "sr_follow": bool(v is not None and v.sr_follow),
            "tsr": bool(v is not None and v.tsr_success),
        }

    # --- gymnasium ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._seed = seed
        if options and "variant" in options:
            params = VariantParams(index=-1, **dict(options["variant"]))
        else:
            params = draw_variant(self.entry.settings.variants, self.np_random, -1)
        self.close()
        with _one_blas_thread():
            self._reset_scene(params)
        return self._observe(), self._info()

    def step(self, action):
        if self.verdict is not None:
            raise RuntimeError("the episode has ended: call reset()")
        s = self.step_index
        ctrl = np.asarray(action, dtype=float).reshape(-1)
        if ctrl.shape != (self.scene.model.nu,):
            raise ValueError(f"action must have {self.scene.model.nu} values, got {ctrl.shape}")
        self.recorder.set_ctrl(s, ctrl)
        sim = self.entry.settings.sim
        reason, diverged = step_and_check(self.scene, self.data, ctrl, self.substeps, sim)
        self.step_index = s + 1
        terminated = reason is not None
        truncated = not terminated and self.step_index >= self.num_steps
        if self.step_index < self.num_steps and not diverged:
            self.recorder.record(self.data, self.step_index)
            if terminated:
                self.recorder.set_ctrl(self.step_index, ctrl)
        if terminated or truncated:
            if terminated:
                self.recorder.rec["ctrl"][self.recorder.last + 1 :] = ctrl
            self.episode = self.recorder.finish(diverged, stop_reason=reason or "")
            metrics = self.entry.settings.metrics
            with _one_blas_thread():
                self.verdict = judge(
                    self.episode, metrics, tsr_rate_hz=metrics.tsr_rate_for(self.variant_demo.fps)
                )
            if self.verdicts_path is not None:
                self._append_verdict(self.verdicts_path)
        return self._observe(), 0.0, terminated, truncated, self._info()

    def _append_verdict(self, path: Path) -> None:
        """One JSON line for the finished episode in ``path`` (see the module docstring)."""
        v = self.verdict
        assert v is not None
        line = {
            "entry": self.entry.id,
            "seed": self._seed,
            "variant": self.variant.to_dict(),
            "steps": self.step_index,
            "success": v.success,
            "sr_grasp": v.sr_grasp,
            "sr_follow": v.sr_follow,
            "tsr": v.tsr_success,
            "drop_cause": v.drop_cause,
            "drop_time_s": v.drop_time_s,
            "ep_m": v.ep_m,
            "er_deg": v.er_deg,
            "failure_reasons": list(v.failure_reasons),
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a") as f:  # one write per line: processes may share it
            f.write(json.dumps(art.json_safe(line)) + "\n")

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return next(iter(self._render_cameras().values()))

    def close(self) -> None:
        views = getattr(self, "_views", None)
        if views is not None:
            views.close()
            self._views = None
