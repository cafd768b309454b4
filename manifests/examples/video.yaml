# A raw RGB video of a right hand, tracked offline with MediaPipe Hands (optional dependency:
#   pip install -e '.[video]', best in a separate venv: it downgrades protobuf),
# with the object's 6-D track from your own pose tracker (object_track) or a HOLD run (object_hold).
output: ../../out/examples_video
defaults:
  hand: adroit
entries:
  - id: video_mug
    source:
      kind: video
      path: /data/captures/mug.mp4
      intrinsics: [910.0, 910.0, 640.0, 360.0]  # fx fy cx cy (px); omit to use horizontal_fov_deg (60)
      hand_size_m: 0.095                         # wrist to middle-finger MCP
      object_track: mug_track.npz                # pose_cam (N,4,4) or pos_cam + quat_wxyz_cam, optional frame_index
      object_mesh: mug.obj
      object_mesh_scale: 1.0
