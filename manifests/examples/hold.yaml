# A HOLD reconstruction of your own video. The pipeline splits the reconstructed object mesh into
# convex hulls with coacd (the default `object.hulls`); lower its centre of mass as HOLD's extra['lower_com_m_hint'] suggests.
output: ../../out/examples_hold
defaults:
  hand: adroit
entries:
  - id: hold_mug
    source:
      kind: hold
      path: /work/hold/code/logs/5c224a94f      # checkpoints/, misc/, mesh_cano/; data/<seq>/build two up
      mano_model: /data/mano_v1_2/models
      source_fps: 15                            # HOLD ran on every 2nd frame of a 30 fps video
      # table_plane: [0.0, -0.8, -0.6, 0.45]    # camera frame, normal up; default: from the object's rest
    object:
      lower_com_m: 0.01
