# Wonik Allegro right hand (MuJoCo Menagerie `wonik_allegro`), 16 joints, four fingers.
# MENAGERIE_ROOT must point at a folder holding Menagerie (tests use ../shared/menagerie).
name: allegro
model:
  source: menagerie
  file: wonik_allegro/right_hand.xml
  root_body: palm
mount:
  joint_names: [wrist_tx, wrist_ty, wrist_tz, wrist_rx, wrist_ry, wrist_rz]
  translation_range_m: 1.5
  kp_translation: 10000.0
  kp_rotation: 300.0
  # Rotor inertia on the wrist hinges keeps the replay stable near the Euler singularity
  # (ry = +-90 deg). Retarget-only over the 40 TCDM tasks: diverged replays 4 -> 0 on LEAP,
  # 1 -> 0 on Allegro; 0.002 / 0.005 / 0.02 all stop them.
  armature_rotation: 0.005
  damping_ratio: 1.0
  # rotate the hand so its palm faces the way Adroit's does at mount zero, away from the mount's
  # Euler-angle singularity (hands.PALM_FRAME_AT_MOUNT_ZERO)
  align_palm: true
# The pad: on the surface of each tip capsule (radius 0.012) on its flexion side (+x in the
# tip body frame, z distal), level with the centre of the distal sphere (z 0.029; thumb 0.043).
fingertips:
  thumb: {body: th_tip, pos: [0.012, 0.0, 0.043]}
  index: {body: ff_tip, pos: [0.012, 0.0, 0.029]}
  middle: {body: mf_tip, pos: [0.012, 0.0, 0.029]}
  ring: {body: rf_tip, pos: [0.012, 0.0, 0.029]}
fingers_left_out: [little]
palm:
  wrist: {body: palm, pos: [-0.0093, 0.0, -0.095]}
  index_mcp: {body: ff_base}
  ring_mcp: {body: rf_base}
finger_actuation:
  kp: 5.0
  damping_ratio: 1.0
gravity_compensation: true
