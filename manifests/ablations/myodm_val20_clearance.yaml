# myodm_val20.yaml with the object clearance of the retargeted fingers (`retarget.max_object_penetration_m:
# 0.005`, ours, off by default: propose.clearance); nothing else changed. docs/hold.md, "The fingers
# are planned inside the object", has what it measured; resumable:
#   .venv/bin/python tools/bench_transfer.py manifests/ablations/myodm_val20_clearance.yaml --pipelines pkda --rows out/carry/val20_clearance.jsonl
output: ../../out/myodm_val20_clearance
defaults:
  hand: adroit
  pipeline: pkda
  control: {control_rate_hz: 50}
  retarget: {variant: world_fingertips, max_object_penetration_m: 0.005}
  adapt: {max_env_steps: 40000, max_train_seconds: 600, extra_env_steps: 60000, extra_train_seconds: 900, extra_budget: restart, extra_rounds: 3}
  export: {camera: false, rerun: false}
entries:
  - {id: apple_pass1, source: {kind: grab-myodm, task: apple_pass1}}
  - {id: bowl_pass1, source: {kind: grab-myodm, task: bowl_pass1}}
  - {id: cubesmall_pass1, source: {kind: grab-myodm, task: cubesmall_pass1}}
  - {id: cup_pass1, source: {kind: grab-myodm, task: cup_pass1}}
  - {id: cylindermedium_lift, source: {kind: grab-myodm, task: cylindermedium_lift}}
  - {id: cylindermedium_pass1, source: {kind: grab-myodm, task: cylindermedium_pass1}}
  - {id: flashlight_on1, source: {kind: grab-myodm, task: flashlight_on1}}
  - {id: gamecontroller_pass1, source: {kind: grab-myodm, task: gamecontroller_pass1}}
  - {id: hammer_pass1, source: {kind: grab-myodm, task: hammer_pass1}}
  - {id: hand_pass1, source: {kind: grab-myodm, task: hand_pass1}}
  - {id: knife_lift, source: {kind: grab-myodm, task: knife_lift}}
  - {id: mouse_pass1, source: {kind: grab-myodm, task: mouse_pass1}}
  - {id: phone_lift, source: {kind: grab-myodm, task: phone_lift}}
  - {id: pyramidlarge_pass1, source: {kind: grab-myodm, task: pyramidlarge_pass1}}
  - {id: pyramidsmall_inspect1, source: {kind: grab-myodm, task: pyramidsmall_inspect1}}
  - {id: spheresmall_inspect1, source: {kind: grab-myodm, task: spheresmall_inspect1}}
  - {id: spheresmall_lift, source: {kind: grab-myodm, task: spheresmall_lift}}
  - {id: toruslarge_lift, source: {kind: grab-myodm, task: toruslarge_lift}}
  - {id: torusmedium_lift, source: {kind: grab-myodm, task: torusmedium_lift}}
  - {id: wineglass_pass1, source: {kind: grab-myodm, task: wineglass_pass1}}
