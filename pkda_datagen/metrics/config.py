"""Every threshold of the judge (:class:`MetricsConfig`), with the paper's values as defaults."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, model_validator


class MetricsConfig(BaseModel):
    """All thresholds of the metrics; defaults are the paper's where it gives one.

    Paper values: ``tsr_window`` 10 and ``tsr_step`` 5 (frames at the TSR rate),
    ``translation_threshold_m`` 0.03, ``tilt_threshold_deg`` 15,
    ``rotation_threshold_deg`` 5, ``dtw_threshold`` 0.3 (Appendix B.1);
    ``grasp_target_tolerance_m`` 0.05 (SR Grasp); ``target_deviation_m`` 0.1
    (o_target, Method C).

    Ours (the paper is silent): ``lifted_height_m`` 0.02 (the reference object
    counts as lifted above its initial height by more than this; the same 0.02 m
    the paper's lift reward switches at), ``follow_tolerance_m`` 0.10 (how far the
    held object may lag the reference while following), ``noise_amplitude_factor``
    1.5 (a single-window intention segment whose governing feature is below this
    multiple of its threshold is low-amplitude noise), ``grasp_hold_s`` 0.2 (SR
    Grasp needs the object held without interruption for this long, so an object
    flung through the target does not count), ``tsr_rate_hz`` (the rate both
    trajectories are resampled to before intention coding; None: the
    demonstration's own fps, see :meth:`tsr_rate_for`), ``slip_tolerance_m``
    0.05 (how far the held object may move in the wrist frame after the grasp
    before SR Follow calls it a slip: the planner assumes no sliding), ``drop_min_s`` 0
    (how long the lifted object must go untouched before SR Follow calls it dropped; 0: a
    single control step does, the reading so far.  A free object falls 8 mm in 0.04 s, and
    a one-step contact gap of an object that follows its reference within 2 cm can flip a
    verdict with when in the control period the contacts are read: ``docs/hold.md``).

    A frozen pydantic model: it is also the manifest's ``metrics:`` section.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    tsr_window: int = Field(default=10, ge=2, le=10_000)
    tsr_step: int = Field(default=5, ge=1, le=10_000)
    translation_threshold_m: float = Field(default=0.03, gt=0, le=10)
    tilt_threshold_deg: float = Field(default=15.0, gt=0, le=180)
    rotation_threshold_deg: float = Field(default=5.0, gt=0, le=180)
    dtw_threshold: float = Field(default=0.3, gt=0, le=1)
    grasp_target_tolerance_m: float = Field(default=0.05, gt=0, le=10)
    target_deviation_m: float = Field(default=0.1, gt=0, le=10)
    lifted_height_m: float = Field(default=0.02, ge=0, le=10)
    follow_tolerance_m: float = Field(default=0.10, gt=0, le=10)
    noise_amplitude_factor: float = Field(default=1.5, ge=1, le=100)
    grasp_hold_s: float = Field(default=0.2, ge=0, le=60)
    slip_tolerance_m: float = Field(default=0.05, gt=0, le=10)
    drop_min_s: float = Field(default=0.0, ge=0, le=10)
    tsr_rate_hz: float | None = Field(default=None, gt=0, le=1000)

    def tsr_rate_for(self, demo_fps: float) -> float:
        """The rate to pass :func:`~pkda_datagen.metrics.judging.judge` for a demonstration recorded at ``demo_fps``."""
        return self.tsr_rate_hz or demo_fps

    @model_validator(mode="after")
    def _check(self) -> "MetricsConfig":
        """Cross-field rules (each field's own range is in its ``Field``)."""
        if self.tsr_step > self.tsr_window:
            raise ValueError(
                f"tsr_step ({self.tsr_step}) must not exceed tsr_window ({self.tsr_window}): "
                "windows would skip frames"
            )
        return self
