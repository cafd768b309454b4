# One TACO sequence (CC BY 4.0) posed with your own MANO model; the tool object by default.
output: ../../out/examples_taco
defaults:
  hand: adroit
entries:
  - id: taco_stir_019
    source:
      kind: taco
      path: "/data/TACO/Hand_Poses/(stir, spoon, bowl)/20231105_019"
      mano_model: /data/mano_v1_2/models
      object: tool
      # table_plane: [0.0, 0.0, 1.0, 0.0]   # TACO world; default: estimated from the object's rest pose
