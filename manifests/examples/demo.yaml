# A Demonstration .npz from your own perception stack (hand keypoints + object poses), made with
#   pkda-datagen make-demo --keypoints hand.npy --object-pose pose.npy --quat-order xyzw \
#       --mesh bottle.obj --fps 30 --licence CC-BY-4.0 --out captures/bottle_take3.npz
# or with Demonstration.from_arrays(...) in Python; the format is docs/demonstration-format.md.
# Paths are relative to this manifest; mesh paths inside the .npz are relative to the .npz.
output: ../../out/examples_demo
defaults:
  hand: adroit
  export: {keep: successes}
entries:
  - id: bottle_take3
    source:
      kind: demo
      path: captures/bottle_take3.npz
