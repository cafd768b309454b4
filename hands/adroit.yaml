# Adroit (ShadowHand-like, 24 hand joints) from the gymnasium-robotics package,
# its `wrist` body mounted on a 6-DoF floating wrist named like Adroit's arm joints.
name: adroit
model:
  source: package
  package: gymnasium_robotics
  file: envs/assets/adroit_hand/adroit_pen.xml
  root_body: wrist
mount:
  joint_names: [ARTx, ARTy, ARTz, ARRx, ARRy, ARRz]
  translation_range_m: 1.5
  kp_translation: 10000.0
  kp_rotation: 300.0
  damping_ratio: 1.0
fingertips:
  thumb: {site: S_thtip}
  index: {site: S_fftip}
  middle: {site: S_mftip}
  ring: {site: S_rftip}
  little: {site: S_lftip}
palm:
  wrist: {body: wrist}
  index_mcp: {body: ffknuckle}
  ring_mcp: {body: rfknuckle}
fingers_left_out: []
# Stock finger servos have kp = 1 and cannot hold anything (PHYSICS.md).
finger_actuation:
  kp: 20.0
  damping_ratio: 1.0
