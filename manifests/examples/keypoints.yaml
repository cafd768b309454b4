# Your own perception stack's output: 21 hand keypoints and 6-D object poses per frame, camera frame.
# Paths are examples, relative to this manifest. Fields: pkda_datagen/sources/keypoints.py.
output: ../../out/examples_keypoints
defaults:
  hand: adroit
entries:
  - id: bottle_take3
    source:
      kind: keypoints
      hand: captures/take3/hand_keypoints.npy    # (T, 21, 3) metres, camera frame; or .csv with 63 numbers per row
      keypoint_order: mediapipe                  # mediapipe (wrist, thumb CMC..tip, index MCP..tip, ...) or mano
      object_poses: captures/take3/bottle.npy    # (T, 7): x y z + quaternion; or (T, 4, 4) object-to-camera
      quat_order: xyzw                           # required for (T, 7) rows: wxyz or xyzw
      object_mesh: captures/meshes/bottle.obj    # metres, the object's own frame
      fps: 30                                    # of the tracks
      fps_out: null                              # resample to this rate; null keeps fps
      licence: "CC-BY-4.0"                       # your data's terms, carried into the dataset card
      task: "pick up the bottle"
      camera_to_table: null                      # a 4x4 camera -> table transform (table top z = 0, z up), or
      table_plane: null                          # [a, b, c, d] in the camera frame, normal up; or neither:
      up_hint: [0.0, -1.0, 0.0]                  #   estimated from the object's rest, up near this (camera frame)
      conditioning:                              # on by default; what it changed is in the entry's log.txt
        enabled: true
        cutoff_hz: 5.0                           # zero-phase Butterworth low-pass; null: no smoothing
        outlier_window: 7                        # frames compared with each object pose
        outlier_position_m: 0.03                 # farther than this from the neighbours' median: an outlier
        outlier_rotation_deg: 15.0               # turned more than this from their mean: an outlier
        hand_near_m: 0.05                        # no fingertip this close to the surface: the object rests
        rigid_palm: true                         # wrist + finger MCPs fitted as one body per frame
