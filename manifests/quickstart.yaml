# The embedded default: two real GRAB demonstrations (MyoSuite's MyoDM files) on Adroit, through the
# full PKDA pipeline: approach on the primary control, grasp and lift with the residual PPO policy
# (ContactAdapt), the rest with the Wrist Trajectory Planner. The PPO budget is kept modest so
# `make demo` takes a few minutes on 2 cores (the default budget is `adapt.max_env_steps: 150000`
# per task; seconds are only a safety net). The datasets keep only successes (the default
# `keep: successes`: grasped, held through the demonstration and TSR); `keep: all` would write the
# failed rollouts too, flagged by the pkda_success / tsr_success columns.
output: ../out/quickstart
defaults:
  hand: adroit
  pipeline: pkda
  seed: 0
  control: {control_rate_hz: 50}
  adapt: {max_env_steps: 40000, max_train_seconds: 600}
  export: {keep: successes}
entries:
  - id: mug_drink3
    source: {kind: grab-myodm, task: mug_drink3}
  - id: cup_pour1
    source: {kind: grab-myodm, task: cup_pour1}
