"""Bounded number types shared by the settings models (manifest sections and source inputs).

Every numeric setting a user can write is range-checked when the manifest loads
(``tests/test_settings_bounds.py`` walks the models and fails on an unbounded
number).  Scalars carry their bounds in ``Field(...)`` beside their default;
elements of tuples use these aliases.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

PositiveLength = Annotated[float, Field(gt=0, le=100)]  # metres
Offset = Annotated[float, Field(ge=-100, le=100)]  # metres, any sign
UpComponent = Annotated[float, Field(ge=-1, le=1)]  # a component of a direction
PlaneCoefficient = Annotated[float, Field(ge=-1e6, le=1e6)]  # a, b, c, d of a x + b y + c z + d = 0
FrictionCoefficient = Annotated[float, Field(ge=0, le=10)]  # MuJoCo sliding / torsional / rolling
RewardWeight = Annotated[float, Field(ge=0, le=1e4)]
LayerWidth = Annotated[int, Field(ge=1, le=8192)]
PixelsOrFocal = Annotated[float, Field(gt=0, le=1e5)]  # fx, fy, cx, cy in pixels
