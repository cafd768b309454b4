"""The gymnasium environment of a manifest entry and its LeRobot EnvConfig."""

import json

import gymnasium as gym
import numpy as np
import pytest

from pkda_datagen import artifacts as art
from pkda_datagen.envs import EnvError, PkdaEnv, PkdaEnvConfig, register_manifest
from pkda_datagen.manifest import load_manifest
from pkda_datagen.runner import RunOptions, run_manifest

MANIFEST = """
output: out
defaults:
  hand: adroit
  max_seconds: 1.2
  control: {control_rate_hz: 25}
  adapt: {max_env_steps: 256, n_steps: 64, n_envs: 1}
  export: {keep: all, lerobot: false, rerun: false, cameras: [{name: front, width: 40, height: 32}, {name: wrist, kind: wrist, width: 40, height: 32}]}
  variants: {object_x_m: [-0.04, 0.04], object_y_m: [-0.04, 0.04], object_yaw_deg: [-20, 20]}
entries:
  - id: mug
    source: {kind: grab-myodm, task: mug_drink3}
  - id: cup
    source: {kind: grab-myodm, task: cup_pour1}
"""


@pytest.fixture(scope="module")
def manifest_path(tmp_path_factory):
    folder = tmp_path_factory.mktemp("env")
    path = folder / "m.yaml"
    path.write_text(MANIFEST)
    run_manifest(load_manifest(path), RunOptions(progress=False, only=["mug"]))
    return path


def test_a_stored_episode_replayed_through_the_env_gets_the_judges_verdict(manifest_path, tmp_path):
    out = load_manifest(manifest_path).output
    stored = art.episode_from_bytes(art.EntryStore(out, "mug").read("transfer"))
    verdict = json.loads(art.EntryStore(out, "mug").read("judge"))
    log = tmp_path / "verdicts.jsonl"
    env = gym.make("gym_pkda/Entry-v0", manifest=str(manifest_path), entry="mug", verdicts=str(log))
    obs, info = env.reset(seed=5, options={"variant": {}})  # the source scene itself
    assert info["is_success"] is False
    np.testing.assert_array_equal(obs["agent_pos"], stored.qpos[0].astype(np.float32))
    for s in range(stored.num_steps):
        obs, _, terminated, truncated, info = env.step(stored.ctrl[s])
        assert not terminated
        if truncated:
            break
    assert s == stored.num_steps - 1
    played = env.unwrapped.episode
    np.testing.assert_array_equal(played.qpos, stored.qpos)
    np.testing.assert_array_equal(played.object_pos_world, stored.object_pos_world)
    assert info["sr_grasp"] == verdict["sr_grasp"] and info["tsr"] == verdict["tsr_success"]
    assert info["is_success"] == art.verdict_from_dict(verdict).success
    assert env.unwrapped.verdict.ep_m == verdict["ep_m"]
    (line,) = [json.loads(t) for t in log.read_text().splitlines()]  # the episode's verdict line
    assert line["entry"] == "mug" and line["seed"] == 5 and line["steps"] == stored.num_steps
    assert line["variant"]["object_yaw_deg"] == 0 and line["variant"]["mass_scale"] == 1
    for key in ("sr_grasp", "sr_follow", "drop_cause"):
        assert line[key] == verdict[key], key
    # the judge's reasons; the stored verdict has the transfer stage's own notes too
    assert line["failure_reasons"] and set(line["failure_reasons"]) <= set(
        verdict["failure_reasons"]
    )
    assert line["tsr"] == verdict["tsr_success"] and line["er_deg"] == verdict["er_deg"]
    assert line["success"] == info["is_success"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(stored.ctrl[0])


def test_the_time_is_observed_as_the_dataset_stores_it(manifest_path, tmp_path):
    """With ``export.time_in_environment_state`` the env's ``environment_state`` ends with the
    episode's time, as the dataset's does; the object pose comes first either way."""
    timed = tmp_path / "m.yaml"
    text = manifest_path.read_text().replace(
        "export: {keep: all,", "export: {time_in_environment_state: true, keep: all,"
    )
    timed.write_text(text.replace("output: out", f"output: {manifest_path.parent / 'out'}"))
    plain = PkdaEnv(str(manifest_path), "mug")
    env = PkdaEnv(str(timed), "mug")
    assert env.observation_space["environment_state"].shape == (8,)
    obs, _ = env.reset(seed=0, options={"variant": {}})
    start, _ = plain.reset(seed=0, options={"variant": {}})
    np.testing.assert_array_equal(obs["environment_state"][:7], start["environment_state"])
    assert obs["environment_state"][7] == 0.0
    stored = art.episode_from_bytes(
        art.EntryStore(load_manifest(manifest_path).output, "mug").read("transfer")
    )
    for s in range(3):
        obs, *_ = env.step(stored.ctrl[s])
    assert obs["environment_state"][7] == pytest.approx(3 / 25)
    env.close()
    plain.close()


def test_a_launched_object_terminates_the_episode_as_the_judge_would(manifest_path, tmp_path):
    """A speed bound below any motion: the first step that moves the object ends the episode,
    terminated, with the rollout's divergence as the verdict's reason (one step_and_check)."""
    bounded = tmp_path / "m.yaml"
    text = manifest_path.read_text().replace(
        "  control: {control_rate_hz: 25}\n",
        "  control: {control_rate_hz: 25}\n  sim: {divergence_object_speed_m_s: 1.0e-9}\n",
    )
    assert "divergence_object_speed_m_s" in text
    bounded.write_text(text.replace("output: out", f"output: {manifest_path.parent / 'out'}"))
    env = PkdaEnv(str(bounded), "mug")
    env.reset(seed=0, options={"variant": {}})
    stored = art.episode_from_bytes(
        art.EntryStore(load_manifest(manifest_path).output, "mug").read("transfer")
    )
    for s in range(stored.num_steps):
        _, _, terminated, truncated, info = env.step(stored.ctrl[s])
        if terminated or truncated:
            break
    assert terminated and not truncated and info["is_success"] is False
    assert env.episode.diverged and env.verdict.diverged
    assert any(
        r.startswith("simulation diverged (object speed") for r in env.verdict.failure_reasons
    )
    env.close()


def test_reset_draws_a_scene_from_the_entrys_ranges(manifest_path):
    env = PkdaEnv(str(manifest_path), "mug")
    base = env.demo.object_pos_world[0]
    starts = []
    for seed in (1000, 1001, 1000):
        obs, _ = env.reset(seed=seed)
        p = env.variant
        assert abs(p.object_yaw_deg) <= 20 and max(map(abs, p.object_shift_xy_m)) <= 0.04
        starts.append(obs["environment_state"][:3])
        np.testing.assert_allclose(
            obs["environment_state"][:2], base[:2] + p.object_shift_xy_m, atol=1e-6
        )
    assert not np.allclose(starts[0], starts[1]) and np.array_equal(starts[0], starts[2])
    assert env.observation_space.contains(obs)
    assert env.action_space.shape == (env.scene.model.nu,)


def test_pixels_come_from_the_entrys_cameras(manifest_path):
    env = PkdaEnv(str(manifest_path), "mug", obs_type="pixels_agent_pos")
    obs, _ = env.reset(seed=3)
    assert set(obs["pixels"]) == {"front", "wrist"}
    assert obs["pixels"]["front"].shape == (32, 40, 3) and obs["pixels"]["front"].dtype == np.uint8
    assert obs["pixels"]["front"].std() > 1  # not a blank image
    assert env.observation_space.contains(obs)
    env.close()


def test_clear_errors_for_an_unknown_or_unrun_entry(manifest_path):
    with pytest.raises(EnvError, match="no entry 'mugg'; entries: mug, cup"):
        PkdaEnv(str(manifest_path), "mugg")
    with pytest.raises(EnvError, match="run `pkda-datagen .* --only cup` first"):
        PkdaEnv(str(manifest_path), "cup")


def test_lerobot_makes_the_env_from_its_config(manifest_path):
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import env_to_policy_features

    assert "gym_pkda/mug" in register_manifest(str(manifest_path))
    cfg = PkdaEnvConfig(task="mug", manifest=str(manifest_path), obs_type="pixels_agent_pos")
    assert cfg.type == "pkda" and cfg.gym_id == "gym_pkda/mug" and cfg.fps == 25
    features = env_to_policy_features(cfg)
    assert features["observation.state"].shape == (30,)
    assert features["observation.environment_state"].shape == (7,)
    assert features["observation.images.front"].shape == (3, 32, 40)
    assert features["action"].shape == (30,)
    envs = make_env(cfg, n_envs=1)
    vec = envs["pkda"][0]
    obs, _ = vec.reset(seed=[7])
    assert obs["agent_pos"].shape == (1, 30)
    obs, *_ = vec.step(np.zeros((1, 30), np.float32))
    vec.close()
