# LEAP right hand (MuJoCo Menagerie `leap_hand`), 16 joints, four fingers.
# MENAGERIE_ROOT must point at a folder holding Menagerie (tests use ../shared/menagerie).
name: leap
model:
  source: menagerie
  file: leap_hand/right_hand.xml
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
  # align_palm (hands.PALM_FRAME_AT_MOUNT_ZERO) is left off here: it cut the diverged retarget-only
  # replays of the 40 TCDM tasks from 4 to 1, but random fast round trips then fell into retargeting
  # local minima on 6 of 16 seeds instead of 3 of 16 (palm rolled by 13-18 degrees).
  align_palm: false
# Middle of the fingertip pad mesh near its distal end (distal body frame, -y distal).
fingertips:
  thumb: {body: th_ds, pos: [0.0, -0.057, -0.0145]}
  index: {body: if_ds, pos: [0.0, -0.045, 0.0145]}
  middle: {body: mf_ds, pos: [0.0, -0.045, 0.0145]}
  ring: {body: rf_ds, pos: [0.0, -0.045, 0.0145]}
fingers_left_out: [little]
palm:
  wrist: {body: palm, pos: [-0.09, -0.0224, -0.0187]}
  index_mcp: {body: if_bs}
  ring_mcp: {body: rf_bs}
finger_actuation:
  kp: 10.0
  damping_ratio: 1.0
gravity_compensation: true
# The retargeted LEAP fingers (1.5x human size) reach human fingertips that sit close together, and
# with self-collision the links block each other: on duck_lift the free fingertips lagged their
# targets by 15-52 mm before any object contact, 1-3 mm without. Retarget-only over the 40 TCDM
# tasks (with the armature above): SR Grasp 2.5 -> 10 %, TSR 5 -> 12.5 %. The object and the table
# still collide with the hand.
self_collision: false
