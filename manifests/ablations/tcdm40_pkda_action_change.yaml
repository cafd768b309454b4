# tcdm40_pkda.yaml with a smoother residual (`adapt.action_change_weight: 20`, ours, off by default:
# r_smooth, minus the mean absolute change of the residual action per step, weighted 20 as the
# paper's alpha_3): whether the stored residual then holds more variants (docs/variants.md,
# "How small a change loses a grasp"); resumable:
#   .venv/bin/python tools/bench_variants.py manifests/ablations/tcdm40_pkda_action_change.yaml --count 25 --rows out/action_change.jsonl
output: ../../out/tcdm40_pkda_action_change
defaults:
  hand: adroit
  pipeline: pkda
  control: {control_rate_hz: 50}
  retarget: {variant: world_fingertips}
  adapt: {max_env_steps: 40000, max_train_seconds: 600, extra_env_steps: 60000, extra_train_seconds: 900, extra_budget: restart, extra_rounds: 3, action_change_weight: 20}
  export: {camera: false, rerun: false}
entries:
  - {id: airplane_fly1, source: {kind: grab-myodm, task: airplane_fly1}}
  - {id: airplane_pass1, source: {kind: grab-myodm, task: airplane_pass1}}
  - {id: alarmclock_lift, source: {kind: grab-myodm, task: alarmclock_lift}}
  - {id: alarmclock_see1, source: {kind: grab-myodm, task: alarmclock_see1}}
  - {id: banana_pass1, source: {kind: grab-myodm, task: banana_pass1}}
  - {id: binoculars_pass1, source: {kind: grab-myodm, task: binoculars_pass1}}
  - {id: cup_drink1, source: {kind: grab-myodm, task: cup_drink1}}
  - {id: cup_pour1, source: {kind: grab-myodm, task: cup_pour1}}
  - {id: duck_inspect1, source: {kind: grab-myodm, task: duck_inspect1}}
  - {id: duck_lift, source: {kind: grab-myodm, task: duck_lift}}
  - {id: elephant_pass1, source: {kind: grab-myodm, task: elephant_pass1}}
  - {id: eyeglasses_pass1, source: {kind: grab-myodm, task: eyeglasses_pass1}}
  - {id: flashlight_lift, source: {kind: grab-myodm, task: flashlight_lift}}
  - {id: flashlight_on2, source: {kind: grab-myodm, task: flashlight_on2}}
  - {id: flute_pass1, source: {kind: grab-myodm, task: flute_pass1}}
  - {id: fryingpan_cook2, source: {kind: grab-myodm, task: fryingpan_cook2}}
  - {id: hammer_use1, source: {kind: grab-myodm, task: hammer_use1}}
  - {id: hand_inspect1, source: {kind: grab-myodm, task: hand_inspect1}}
  - {id: headphones_pass1, source: {kind: grab-myodm, task: headphones_pass1}}
  - {id: stamp_stamp1, source: {kind: grab-myodm, task: stamp_stamp1}}
  - {id: knife_chop1, source: {kind: grab-myodm, task: knife_chop1}}
  - {id: lightbulb_pass1, source: {kind: grab-myodm, task: lightbulb_pass1}}
  - {id: mouse_lift, source: {kind: grab-myodm, task: mouse_lift}}
  - {id: mouse_use1, source: {kind: grab-myodm, task: mouse_use1}}
  - {id: mug_drink3, source: {kind: grab-myodm, task: mug_drink3}}
  - {id: piggybank_use1, source: {kind: grab-myodm, task: piggybank_use1}}
  - {id: scissors_use1, source: {kind: grab-myodm, task: scissors_use1}}
  - {id: spheremedium_lift, source: {kind: grab-myodm, task: spheremedium_lift}}
  - {id: stapler_lift, source: {kind: grab-myodm, task: stapler_lift}}
  - {id: toothbrush_lift, source: {kind: grab-myodm, task: toothbrush_lift}}
  - {id: toothpaste_lift, source: {kind: grab-myodm, task: toothpaste_lift}}
  - {id: toruslarge_inspect1, source: {kind: grab-myodm, task: toruslarge_inspect1}}
  - {id: train_play1, source: {kind: grab-myodm, task: train_play1}}
  - {id: watch_lift, source: {kind: grab-myodm, task: watch_lift}}
  - {id: waterbottle_lift, source: {kind: grab-myodm, task: waterbottle_lift}}
  - {id: waterbottle_shake1, source: {kind: grab-myodm, task: waterbottle_shake1}}
  - {id: wineglass_drink1, source: {kind: grab-myodm, task: wineglass_drink1}}
  - {id: wineglass_drink2, source: {kind: grab-myodm, task: wineglass_drink2}}
  - {id: wineglass_toast1, source: {kind: grab-myodm, task: wineglass_toast1}}
  - {id: stanfordbunny_inspect1, source: {kind: grab-myodm, task: stanfordbunny_inspect1}}
