"""What varies between the episodes made from one demonstration (manifest ``variants:``).

Each manifest entry with ``variants.count > 0`` is followed by that many *variant
entries* ``<id>.v000``, ``<id>.v001``, ...  Variant ``k`` draws its parameters
from ``numpy.random.default_rng([seed, crc32(id), k])``, each uniformly from its
range, so a variant never changes when the count grows and two manifests with
the same seed make the same variants.  Example::

    defaults:
      variants:
        count: 100
        seed: 0
        object_x_m: [-0.05, 0.05]     # the object's start on the table (world x, y)
        object_y_m: [-0.05, 0.05]
        object_yaw_deg: [-30, 30]     # a turn about the vertical through the object's start
        mass_scale: [0.8, 1.2]
        friction_scale: [0.8, 1.2]
        hand_offset_m: [-0.02, 0.02]  # the hand's start, each of x, y, z
        gain_scale: [1.0, 1.0]        # the hand's actuator gains (optional)

``successes: N`` stops at the N-th successful variant: the later ones are not run (or, when they
ran already, not exported), so "100 successful episodes" is ``{count: 300, successes: 100}``
whatever the success rate (up to ``count``).  A range ``[a, a]`` holds that quantity at ``a``; with every range at its
default each variant replays the source episode exactly (a test checks this).
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from pkda_datagen.poses import RigidMotion

Range = tuple[float, float]
_Scale = Annotated[float, Field(gt=0, le=100)]
_Shift = Annotated[float, Field(ge=-1, le=1)]
_Degrees = Annotated[float, Field(ge=-180, le=180)]


class VariantSettings(BaseModel):
    """How many variants of an entry to make and the ranges their parameters are drawn from."""

    model_config = ConfigDict(extra="forbid")

    count: int = Field(default=0, ge=0, le=100_000)
    seed: int = Field(default=0, ge=0, le=2**31 - 1)
    object_x_m: tuple[_Shift, _Shift] = (0.0, 0.0)
    object_y_m: tuple[_Shift, _Shift] = (0.0, 0.0)
    object_yaw_deg: tuple[_Degrees, _Degrees] = (0.0, 0.0)
    mass_scale: tuple[_Scale, _Scale] = (1.0, 1.0)
    friction_scale: tuple[_Scale, _Scale] = (1.0, 1.0)
    hand_offset_m: tuple[_Shift, _Shift] = (0.0, 0.0)
    gain_scale: tuple[_Scale, _Scale] = (1.0, 1.0)
    # stop once this many variants of the entry are successes (in variant order): count is then the
    # most that are made; None makes all of them
    successes: int | None = Field(default=None, ge=1, le=100_000)
    # a failing variant's residual policy trained on for this many PPO env steps in its own scene,
    # from the stored one (at least one PPO rollout, adapt.n_steps); 0: off (the default)
    fine_tune_env_steps: int = Field(default=0, ge=0, le=10_000_000)
    # ours, off by default (0): the source entry's residual trained on for this many PPO env steps
    # over robust_scenes scenes drawn from these ranges (the source scene among them), for the
    # variants to replay; the checkpoint kept is the one that best holds robust_checks further
    # draws (variants.robust).  The source's own episode keeps the policy that made it.
    robust_env_steps: int = Field(default=0, ge=0, le=10_000_000)
    # ours, off by default: ContactAdapt's own PPO trains over the source scene and robust_scenes
    # scenes drawn from these ranges (each episode in one), so the stored policy is trained for the
    # variants from the start; its candidates are still judged on the source alone
    robust_from_start: bool = False
    robust_scenes: int = Field(default=16, ge=1, le=256)
    robust_checks: int = Field(default=8, ge=0, le=256)
    # ours, off by default (0): ContactAdapt trains on past its first judged success on the source
    # (within the env step budget it is in: a success in adapt.max_env_steps gets no extra budget)
    # until a candidate that succeeds on the source also holds this many of the robust_checks
    # drawn scenes; it keeps the source success that holds the most
    robust_stop_checks: int = Field(default=0, ge=0, le=256)
    # ours, off by default (0, 0): the hand executes the stored policy's targets plus a correlated
    # Gaussian disturbance (this standard deviation on angle targets, on slide targets in metres;
    # correlation time execution_noise_correlation_s) and the episode records the undisturbed
    # targets, so the dataset shows how the expert corrects (variants.noise; pkda pipeline only)
    execution_noise_rad: float = Field(default=0.0, ge=0, le=1)
    execution_noise_m: float = Field(default=0.0, ge=0, le=0.1)
    execution_noise_correlation_s: float = Field(default=0.1, gt=0, le=10)
    # a Rerun recording per variant (the source entry always has its own)
    rerun: bool = False

    @property
    def execution_noise_on(self) -> bool:
        """Whether the variants' replays are disturbed (``execution_noise_rad`` or ``_m`` > 0)."""
        return self.execution_noise_rad > 0 or self.execution_noise_m > 0

    @model_validator(mode="after")
    def _ordered(self) -> "VariantSettings":
        for name in _RANGES:
            low, high = getattr(self, name)
            if low > high:
                raise ValueError(
                    f"variants.{name}: [low, high] needs low <= high, got {[low, high]}"
                )
        if self.robust_stop_checks > self.robust_checks:
            raise ValueError(
                f"variants.robust_stop_checks ({self.robust_stop_checks}) cannot exceed "
                f"variants.robust_checks ({self.robust_checks}), the drawn scenes it counts"
            )
        return self


_RANGES = (
    "object_x_m",
    "object_y_m",
    "object_yaw_deg",
    "mass_scale",
    "friction_scale",
    "hand_offset_m",
    "gain_scale",
)


@dataclass(frozen=True)
class VariantParams:
    """One variant's drawn parameters (see the module docstring for their meaning)."""

    index: int
    object_shift_xy_m: tuple[float, float] = (0.0, 0.0)
    object_yaw_deg: float = 0.0
    mass_scale: float = 1.0
    friction_scale: float = 1.0
    hand_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gain_scale: float = 1.0

    @property
    def moves_object(self) -> bool:
        return self.object_yaw_deg != 0.0 or any(v != 0.0 for v in self.object_shift_xy_m)

    @property
    def moves_hand(self) -> bool:
        return any(v != 0.0 for v in self.hand_offset_m)

    def object_motion(self, object_start_world: np.ndarray) -> RigidMotion:
        """The world motion taking the source's object start pose to this variant's: a turn by the yaw
        about the vertical through the start position, then the shift along the table."""
        if not self.moves_object:
            return RigidMotion.identity()
        return RigidMotion.on_table(
            np.deg2rad(self.object_yaw_deg),
            np.asarray(object_start_world, dtype=float),
            np.asarray(self.object_shift_xy_m, dtype=float),
        )

    def to_dict(self) -> dict:
        """The parameters as written into the episode's line of ``meta/pkda_episodes.jsonl``."""
        d = asdict(self)
        d["object_shift_xy_m"] = list(self.object_shift_xy_m)
        d["hand_offset_m"] = list(self.hand_offset_m)
        return d


def variant_id(entry_id: str, index: int) -> str:
    return f"{entry_id}.v{index:03d}"


def draw_variant(settings: VariantSettings, rng: np.random.Generator, index: int) -> VariantParams:
    """One variant's parameters, each drawn uniformly from its range with ``rng`` (a range
    ``[a, a]`` draws nothing)."""

    def draw(name: str, size: int | None = None):
        low, high = getattr(settings, name)
        if low == high:
            return low if size is None else np.full(size, low)
        return rng.uniform(low, high, size)

    x, y = float(draw("object_x_m")), float(draw("object_y_m"))
    hand = np.asarray(draw("hand_offset_m", 3), dtype=float)
    return VariantParams(
        index=index,
        object_shift_xy_m=(x, y),
        object_yaw_deg=float(draw("object_yaw_deg")),
        mass_scale=float(draw("mass_scale")),
        friction_scale=float(draw("friction_scale")),
        hand_offset_m=(float(hand[0]), float(hand[1]), float(hand[2])),
        gain_scale=float(draw("gain_scale")),
    )


#: The draw streams of the robust residual's scenes (:mod:`pkda_datagen.variants.robust`): seeded
#: apart from the variants themselves (``[seed, crc, index]``) by a last, non-zero element (numpy's
#: seed sequences ignore trailing zeros), so the checkpoint is never chosen on the draws it is then
#: measured on.
ROBUST_TRAINING_STREAM, ROBUST_CHECK_STREAM = 1, 2
#: The stream of a variant's execution noise (``variants.execution_noise_rad``, ``_m``), apart from its
#: draw.
EXECUTION_NOISE_STREAM = 3


def variant_rng(
    settings: VariantSettings, entry_id: str, index: int, stream: int = 0
) -> np.random.Generator:
    """The random stream ``default_rng([seed, crc32(entry_id), index, stream])``: variant ``index``'s
    draw (``stream`` 0: numpy's seed sequences ignore the trailing zero), or one of the streams kept
    apart from the draws (:data:`ROBUST_TRAINING_STREAM`, :data:`ROBUST_CHECK_STREAM`,
    :data:`EXECUTION_NOISE_STREAM`)."""
    crc = zlib.crc32(entry_id.encode("utf-8"))
    return np.random.default_rng([settings.seed, crc, index, stream])


def sample_robust_draws(
    settings: VariantSettings, entry_id: str, stream: int, count: int
) -> list[VariantParams]:
    """``count`` draws from the variant ranges on ``stream`` (:data:`ROBUST_TRAINING_STREAM` or
    :data:`ROBUST_CHECK_STREAM`), none of them one of the entry's variants."""
    return [
        draw_variant(settings, variant_rng(settings, entry_id, k, stream), k) for k in range(count)
    ]


def sample_variants(settings: VariantSettings, entry_id: str) -> list[VariantParams]:
    """The ``settings.count`` variants of entry ``entry_id`` (deterministic, see the module docstring)."""
    return [
        draw_variant(settings, variant_rng(settings, entry_id, k), k) for k in range(settings.count)
    ]
