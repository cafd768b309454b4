"""RL-Configurator pieces without a simulator: pre-grasp selection and grasp fingers."""

import numpy as np
import pytest

from pkda_datagen.adapt.configure import grasp_fingers, select_pregrasp


def test_nearest_is_the_closest_contact_free_state_before_first_contact():
    d = np.array([0.30, 0.20, 0.08, 0.04, 0.02, 0.01, 0.05])
    contact = np.array([0, 0, 0, 0, 0, 1, 0], bool)
    # the closest (0.01) touches the object; the nearest before the first contact is step 4
    assert select_pregrasp(d, contact, last_step=10).step == 4
    # the last allowed step caps the candidates
    assert select_pregrasp(d, contact, last_step=2).step == 2


def test_distance_triggers_are_the_first_state_within_the_threshold():
    d = np.array([0.30, 0.12, 0.09, 0.04, 0.02, 0.01])
    contact = np.zeros(6, bool)
    assert select_pregrasp(d, contact, 10, "distance", 0.1).step == 2
    assert select_pregrasp(d, contact, 10, "distance", 0.05).step == 3
    assert select_pregrasp(d, contact, 10, "nearest").step == 5
    # never that close before contact: the nearest one, with a note
    far = select_pregrasp(d, np.array([0, 0, 1, 0, 0, 0], bool), 10, "distance", 0.05)
    assert far.step == 1 and "never within 0.05" in far.note


def test_no_pregrasp_when_touching_from_the_start():
    choice = select_pregrasp(np.array([0.1, 0.05]), np.array([True, False]), 5)
    assert choice.step is None and "no pre-grasp" in choice.note
    with pytest.raises(ValueError):
        select_pregrasp(np.array([0.1]), np.array([False]), 5, "sometimes")


def test_grasp_fingers_use_the_human_contacts():
    fingers = ["thumb", "index", "middle", "ring", "little"]
    assert grasp_fingers(fingers, np.array([1, 1, 0, 0, 0], bool)) == [0, 1]
    assert grasp_fingers(fingers[:4], np.zeros(5, bool)) == [0, 1, 2, 3]
