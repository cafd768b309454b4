# A native GRAB sequence (https://grab.is.tue.mpg.de, MPI non-commercial licence) posed with your own MANO model.
# Paths are examples: point them at your GRAB download. Relative paths in `source` other than `path`
# resolve against the folder of `path`.
output: ../../out/examples_grab
defaults:
  hand: adroit
entries:
  - id: s1_mug_pass_1
    source:
      kind: grab
      path: /data/GRAB/grab/s1/mug_pass_1.npz   # assets (tools/...) are found two folders up, or set assets_root
      mano_model: /data/mano_v1_2/models          # folder with MANO_RIGHT.pkl; or set env PKDA_MANO_DIR
      fps: 30                                     # resampled from GRAB's 120 fps; null keeps 120
