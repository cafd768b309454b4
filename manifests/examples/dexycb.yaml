# One DexYCB sequence seen by one camera (CC BY-NC 4.0). No MANO model needed: joint_3d gives the hand.
output: ../../out/examples_dexycb
defaults:
  hand: adroit
entries:
  - id: dexycb_s01_141754
    source:
      kind: dexycb
      path: /data/dex-ycb/20200709-subject-01/20200709_141754   # calibration/ and models/ two folders up
      camera: "836212060125"                                     # omit for the calibration's master camera
