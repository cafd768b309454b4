"""variants.noise: the execution noise's statistics, its per-actuator units and its contract."""

import mujoco
import numpy as np
import pytest

from pkda_datagen.variants.noise import ExecutionNoise, actuator_noise_std

_MODEL = """
<mujoco>
  <worldbody>
    <body>
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom size="0.1" mass="1"/>
      <body>
        <joint name="hinge" type="hinge" axis="0 0 1"/>
        <geom size="0.1" mass="1" pos="0.2 0 0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <position name="p_slide" joint="slide" kp="10" ctrlrange="-1.5 1.5"/>
    <position name="p_hinge" joint="hinge" kp="10" ctrlrange="-6.28 6.28"/>
    {extra}
  </actuator>
</mujoco>
"""


def _noise(std, rate=50.0, tau=0.1, seed=0, ctrl_range=None):
    std = np.asarray(std, dtype=float)
    if ctrl_range is None:
        ctrl_range = np.tile([-100.0, 100.0], (std.size, 1))
    return ExecutionNoise(std, tau, ctrl_range, rate, np.random.default_rng(seed))


def test_the_disturbance_has_the_set_spread_and_correlation_time():
    rate, tau, n = 50.0, 0.1, 40_000
    noise = _noise([0.05, 0.0], rate, tau)
    d = np.array([noise(s, np.zeros(2)) for s in range(n)])
    assert np.all(d[:, 1] == 0)  # no spread, no disturbance
    assert np.std(d[:, 0]) == pytest.approx(0.05, rel=0.1)
    lag1 = np.corrcoef(d[:-1, 0], d[1:, 0])[0, 1]
    assert lag1 == pytest.approx(np.exp(-1 / (rate * tau)), abs=0.02)  # 0.819


def test_same_stream_same_disturbance_and_targets_stay_in_range():
    a, b = _noise([0.3], seed=4), _noise([0.3], seed=4)
    assert [a(s, np.zeros(1))[0] for s in range(20)] == [b(s, np.zeros(1))[0] for s in range(20)]
    clipped = _noise([5.0], ctrl_range=[[-0.1, 0.2]])
    out = np.array([clipped(s, np.array([0.15]))[0] for s in range(200)])
    assert out.min() >= -0.1 and out.max() <= 0.2 and np.ptp(out) > 0


def test_steps_come_in_order_from_zero():
    noise = _noise([0.1])
    noise(0, np.zeros(1))
    with pytest.raises(ValueError, match="expected 1"):
        noise(2, np.zeros(1))


def test_slides_get_metres_and_hinges_radians():
    model = mujoco.MjModel.from_xml_string(_MODEL.format(extra=""))
    np.testing.assert_array_equal(actuator_noise_std(model, 0.05, 0.004), [0.004, 0.05])


def test_an_actuator_without_a_control_range_is_named():
    extra = '<motor name="free_motor" joint="hinge"/>'
    model = mujoco.MjModel.from_xml_string(_MODEL.format(extra=extra))
    with pytest.raises(ValueError, match="free_motor"):
        actuator_noise_std(model, 0.05, 0.004)
