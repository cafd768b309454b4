"""JointVelocityFilter: the low-pass filter of the residual's observed joint velocities."""

import numpy as np
import pytest

from pkda_datagen.adapt.velocity_filter import JointVelocityFilter


def test_no_time_constant_passes_the_velocities_through():
    f = JointVelocityFilter(0.0, 25.0)
    for v in ([1.0, -2.0], [5.0, 0.0], [-3.0, 4.0]):
        np.testing.assert_array_equal(f(np.array(v)), v)


def test_the_average_starts_at_the_first_velocity_and_moves_by_dt_over_tau_plus_dt():
    f = JointVelocityFilter(0.12, 25.0)  # dt = 0.04 s: weight 0.04 / 0.16 = 0.25
    np.testing.assert_allclose(f(np.array([4.0])), [4.0])
    np.testing.assert_allclose(f(np.array([0.0])), [3.0])
    np.testing.assert_allclose(f(np.array([0.0])), [2.25])
    f.reset()
    np.testing.assert_allclose(f(np.array([-1.0])), [-1.0])  # a new episode starts afresh


def test_an_impact_moves_the_filtered_velocity_by_a_fraction_of_its_jump():
    f = JointVelocityFilter(0.1, 50.0)  # weight 0.02 / 0.12 = 1/6
    f(np.zeros(3))
    np.testing.assert_allclose(f(np.array([6.0, 0.0, -6.0])), [1.0, 0.0, -1.0])


def test_the_returned_velocity_is_a_copy_of_the_state():
    f = JointVelocityFilter(0.1, 50.0)
    out = f(np.ones(2))
    out[:] = 99.0
    np.testing.assert_allclose(f(np.ones(2)), [1.0, 1.0])


@pytest.mark.parametrize("tau, rate", [(-0.1, 25.0), (0.1, 0.0)])
def test_bad_settings_are_refused(tau, rate):
    with pytest.raises(ValueError, match="velocity filter"):
        JointVelocityFilter(tau, rate)
