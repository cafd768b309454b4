# The embedded default: two real GRAB demonstrations (MyoSuite's MyoDM files) on Adroit.
# Until the ContactAdapt stage lands this is the paper's retarget-only baseline
# (primary control alone, the AnyTeleop row of Table 1), so `keep: all` writes the
# rollouts even when they fail, flagged by the tsr_success / pkda_success columns.
output: ../out/quickstart
defaults:
  hand: adroit
  seed: 0
  control: {control_rate_hz: 50}
  export: {keep: all}
entries:
  - id: mug_drink3
    source: {kind: grab-myodm, task: mug_drink3}
  - id: cup_pour1
    source: {kind: grab-myodm, task: cup_pour1}
