"""pkda-datagen: human hand-object demonstrations to dexterous robot-hand datasets (PKDA)."""

import os as _os

# Headless rendering by default; a user may still choose osmesa or glfw.
_os.environ.setdefault("MUJOCO_GL", "egl")
# SVT-AV1 (LeRobot's video encoder) prints a banner per episode at its default level.
_os.environ.setdefault("SVT_LOG", "1")

__version__ = "0.1.0"
