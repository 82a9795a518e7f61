"""Study 3's weakness measurement (research.detector.calibrate --weakness): the mirrored region, the Wilson
interval against its closed form, the bearings on each side, and the plan's choice rule."""
from __future__ import annotations

import math

import numpy as np
import pytest

from research.detector import calibrate
from research.detector.dataset import render_samples
from sim.camera import attenuation_map
from sim.params import CameraParams


def test_right_half_is_left_half_mirrored():
    left = attenuation_map(CameraParams(fog_region="left_half", fog_attenuation_per_m=2.0))
    right = attenuation_map(CameraParams(fog_region="right_half", fog_attenuation_per_m=2.0))
    assert np.array_equal(left[::-1], right) and np.sum(right == 2.0) == len(right) // 2


@pytest.mark.parametrize("k, n", [(0, 10), (5, 10), (27, 500)])
def test_wilson_interval_matches_its_closed_form(k, n):
    z, p = 1.959963984540054, k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    assert calibrate.wilson_ci(k, n) == pytest.approx([centre - half, centre + half], rel=1e-9, abs=1e-12)


@pytest.mark.parametrize("bearing, side", [("left_half", -1), ("right_half", 1)])
def test_the_half_bearings_put_the_box_centre_in_that_half(bearing, side):
    width = CameraParams().width_px
    centres = [(s.box[0] + s.box[2]) / 2 for s in render_samples(12, 35_990, vary_water=False, bearing=bearing,
                                                                 negatives=0.0, min_distance_m=2.5, max_distance_m=5.0)
               if s.box is not None]
    assert len(centres) >= 10 and all(np.sign(c - width / 2) == side for c in centres)


class BlindDetector:
    def detect(self, rgb):
        return np.zeros((0, 5))


def test_a_detector_that_sees_nothing_meets_the_rule_on_the_first_rung():
    result = calibrate.measure_weakness(BlindDetector(), "right_half", [0.5, 1.0], frames=2)
    first = result["rungs"][0]
    assert result["chosen_fog_attenuation_per_m"] == 0.5 and first["meets_rule"]
    assert all(c["weak"]["recall"] == 0.0 and c["weak"]["frames_with_diver"] == 2 for c in first["cells"])
    assert [c["distance_m"] for c in first["cells"]] == [list(c) for c in calibrate.WEAKNESS_CELLS_M]
