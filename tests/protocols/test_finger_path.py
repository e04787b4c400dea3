"""The nominal finger's path against the typical simulated finger it was read from."""

from __future__ import annotations

import math

import numpy as np
import pytest

from exo_driver.runtime.clock import SyntheticClock
from exo_driver.sim.simulated_finger import PATIENTS, SimulatedFinger
from protocols.finger_path import (
    DIP_AS_PIP,
    LONGEST_EXCURSION_DEG,
    along_path,
    distal_excursion_deg,
    nearest_on_path,
    off_path,
    on_path,
)


def typical_path() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(excursion, PIP, DIP) in degrees of the typical simulated finger's own equilibrium table."""
    finger = SimulatedFinger(SyntheticClock(), patient=PATIENTS["typical"])
    angles = np.degrees(np.array(finger._channels[1].angles_rad))
    excursion = angles[:, 0] + DIP_AS_PIP * angles[:, 1]
    inside = excursion <= LONGEST_EXCURSION_DEG
    return excursion[inside], angles[inside, 0], angles[inside, 1]


def test_the_path_is_the_typical_fingers_within_half_a_degree_of_pip_and_one_of_dip():
    excursion, pip, dip = typical_path()
    held = np.array([on_path(e) for e in excursion])
    assert np.abs(held[:, 0] - pip).max() <= 0.5
    assert np.abs(held[:, 1] - dip).max() <= 1.0


def test_the_path_spends_each_excursion_it_is_given():
    for e in np.linspace(0.0, LONGEST_EXCURSION_DEG, 97):
        pip, dip = on_path(float(e))
        assert distal_excursion_deg(pip, dip) == pytest.approx(e, abs=1e-9) and dip >= -1e-9


def test_a_partial_hook_fist_is_held_as_the_pip_alone():
    pip, dip = on_path(distal_excursion_deg(60.0, 43.0))
    assert (round(pip), round(dip)) == (83, 0)


@pytest.mark.parametrize("fraction", [0.1, 1 / 3, 0.5, 2 / 3, 0.9])
def test_a_warm_up_is_a_point_of_the_path_a_share_of_the_way(fraction):
    mcp, pip, dip = along_path((85.0, 95.0, 70.0), fraction)
    assert mcp == pytest.approx(85.0 * fraction)
    assert distal_excursion_deg(pip, dip) == pytest.approx(fraction * distal_excursion_deg(95.0, 70.0))
    assert (pip, dip) == pytest.approx(on_path(fraction * distal_excursion_deg(95.0, 70.0)))


def test_the_targets_offered_for_one_off_the_path_are_on_it_and_inside_the_limits():
    off = off_path((0.0, 80.0, 65.0), 5.0, (100.0, 80.0))
    assert off is not None and off.joint == "pip" and off.past_deg == pytest.approx(14.7, abs=0.1)
    for offered in (off.nearest, off.gentler):
        assert offered is not None and off_path((0.0, *offered), 5.0) is None
    assert off.gentler[0] <= 80 and off.gentler[1] <= 65  # bends neither joint further than asked
    assert off_path((0.0, 95.0, 65.0), 5.0) is None  # tendon-glide-standard's hook fist


def test_no_target_is_offered_where_none_fits():
    # nothing on the path has its DIP at or below -10° but straight, and straight is DIP 0
    assert nearest_on_path((40.0, -10.0), 5.0, (40.0, -10.0)) is None
    assert math.isfinite(off_path((0.0, 40.0, -10.0), 5.0, (100.0, 80.0)).past_deg)
