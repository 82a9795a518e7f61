"""Study 3's weakness measurement (research.detector.calibrate --weakness): the mirrored region, the bearings on
each side, the centre bands, and the plan's choice rule."""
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


@pytest.mark.parametrize("bearing, side", [("left_half", -1), ("right_half", 1)])
def test_the_half_bearings_put_the_box_centre_in_that_half(bearing, side):
    width = CameraParams().width_px
    centres = [(s.box[0] + s.box[2]) / 2 for s in render_samples(12, 35_990, vary_water=False, bearing=bearing,
                                                                 negatives=0.0, min_distance_m=2.5, max_distance_m=5.0)
               if s.box is not None]
    assert len(centres) >= 10 and all(np.sign(c - width / 2) == side for c in centres)


@pytest.mark.parametrize("side, sign", [("left_half", 1), ("right_half", -1)])
def test_a_centre_bands_bearings_project_to_its_edges_plus_the_roll_margin(side, sign):
    """A diver straight ahead at bearing fraction f of the half field of view h is at x = tan(f h) / tan(h) of the
    half width (pinhole); the range is the band's, widened by the margin, inside the half's outer bearing."""
    base, m = CameraParams(), calibrate.CENTRE_BAND_ROLL_MARGIN
    h = math.atan(base.width_px / 2 / base.fx_px)
    lo, hi = sorted(sign * f for f in calibrate.band_bearings((0.2, 0.35), side, base))
    assert math.tan((lo + m) * h) / math.tan(h) == pytest.approx(0.2, rel=1e-9)
    assert math.tan((hi - m) * h) / math.tan(h) == pytest.approx(0.35, rel=1e-9)
    near = sorted(sign * f for f in calibrate.band_bearings((0.0, 0.1), side, base))
    far = sorted(sign * f for f in calibrate.band_bearings((0.6, 1.0), side, base))
    assert near[0] == pytest.approx(-m) and far[1] == pytest.approx(0.95)


class BlindDetector:
    def detect(self, rgb):
        return np.zeros((0, 5))


def test_a_centre_band_counts_only_frames_whose_box_centre_is_in_it(monkeypatch):
    seen = []
    real = calibrate.render_samples

    def recording(*args, **kwargs):
        for sample in real(*args, **kwargs):
            seen.append(sample)
            yield sample
    monkeypatch.setattr(calibrate, "render_samples", recording)
    base = CameraParams()
    got = calibrate.measure_half(BlindDetector(), "left_half", "left_half", base, (2.5, 3.5), 4, 36_990, (0.1, 0.2))
    x_c = [((s.box[0] + s.box[2]) / 2 - base.width_px / 2) / (base.width_px / 2) for s in seen if s.box is not None]
    in_band = [x for x in x_c if -0.2 < x <= -0.1]
    assert got["frames_with_diver"] == len(in_band) == 4 and got["recall"] == 0.0


def test_the_banded_measurement_has_a_weak_and_a_clear_half_per_cell_and_band_each_on_its_own_seed(monkeypatch):
    monkeypatch.setattr(calibrate, "WEAKNESS_CELLS_M", ((2.5, 3.5),))
    monkeypatch.setattr(calibrate, "CENTRE_BANDS", ((0.0, 0.2), (0.2, 1.0)))
    seeds = []
    real = calibrate.measure_half

    def recording(detector, region, side, base, cell, frames, seed, band):
        seeds.append((side, band, seed))
        return real(detector, region, side, base, cell, frames, seed, band)
    monkeypatch.setattr(calibrate, "measure_half", recording)
    got = calibrate.measure_banded_weakness(BlindDetector(), "right_half", calibrate.blur_noise_rungs([(8, 64)]), 2)
    rung = got["rungs"][0]
    assert rung["abs_x_c_edges"] == [0.0, 0.2, 1.0]
    assert [(c["distance_m"], c["abs_x_c"]) for c in rung["cells"]] == [([2.5, 3.5], [0.0, 0.2]), ([2.5, 3.5], [0.2, 1.0])]
    assert all(c[h]["frames_with_diver"] == 2 and c[h]["recall"] == 0.0 for c in rung["cells"] for h in ("weak", "clear"))
    j0 = calibrate.BANDED_SEED0 + 2 * 1 * 1 * 2  # right_half: after the left half's seeds
    assert seeds == [("right_half", (0.0, 0.2), j0), ("left_half", (0.0, 0.2), j0 + 1),
                     ("right_half", (0.2, 1.0), j0 + 2), ("left_half", (0.2, 1.0), j0 + 3)]


@pytest.mark.parametrize("rungs", [calibrate.attenuation_rungs([0.5, 1.0]), calibrate.blur_noise_rungs([(1, 8), (4, 32)])])
def test_a_detector_that_sees_nothing_meets_every_cell_and_still_no_rung(rungs):
    result = calibrate.measure_weakness(BlindDetector(), "right_half", rungs, frames=2)
    first = result["rungs"][0]
    assert all(c["meets_rule"] for c in first["cells"]) and not first["meets_rule"]  # only vacuously: no confidence
    assert result["chosen_camera"] is None
    assert all(c["weak"]["recall"] == 0.0 and c["weak"]["frames_with_diver"] == 2 for c in first["cells"])
    assert [c["distance_m"] for c in first["cells"]] == [list(c) for c in calibrate.WEAKNESS_CELLS_M]


def test_a_rung_qualifies_with_one_cell_of_weak_detections_and_the_others_empty():
    seen = {"weak": {"recall": 0.5, "mean_confidence": 0.4}, "meets_rule": True}
    empty = {"weak": {"recall": 0.0, "mean_confidence": None}, "meets_rule": True}
    assert calibrate.rung_meets_rule([seen, empty, empty])
    assert not calibrate.rung_meets_rule([empty, empty, empty])
    assert not calibrate.rung_meets_rule([{**seen, "meets_rule": False}, empty, empty])


def half(recall, confidence):
    return {"recall": recall, "mean_confidence": confidence}


@pytest.mark.parametrize("weak, clear, ok", [
    (half(0.70, 0.54), half(1.0, 0.90), True),     # 30% misses, 0.6 x the clear confidence: both at the bound
    (half(0.71, 0.50), half(1.0, 0.90), False),    # 29% misses
    (half(0.50, 0.55), half(1.0, 0.90), False),    # confidence 0.61 x
    (half(0.0, None), half(1.0, 0.90), True),      # nothing detected: no confidence to compare
    (half(None, None), half(None, None), False),   # no frame with the diver in view
])
def test_the_choice_rule_per_cell(weak, clear, ok):
    assert calibrate.meets_rule(weak, clear) is ok


def test_blur_and_noise_touch_only_the_fog_region():
    """A vertical step edge inside the left half blurs to the Gaussian's CDF (sigma 3 px); the noise's standard
    deviation is the parameter's; the right half is left exactly as it was."""
    from scipy.stats import norm

    from sim.camera import degrade_fog_region

    p = CameraParams(fog_region="left_half", fog_blur_sigma_px=3.0)
    image = np.zeros((p.height_px, p.width_px, 3), np.float32)
    image[:, 80:] = 100.0  # the step at column 80, well inside the left half (0..160)
    out = degrade_fog_region(image, p, np.random.default_rng(0))
    cols = np.arange(70, 91)
    expected = 100.0 * norm.cdf((cols + 0.5 - 80) / 3.0)  # pixel centres at i + 0.5
    assert out[120, cols, 0] == pytest.approx(expected, abs=0.02 * 100.0)
    assert np.array_equal(out[:, 160:], image[:, 160:])
    noisy = degrade_fog_region(image, CameraParams(fog_region="right_half", fog_noise_std_dn=20.0), np.random.default_rng(1))
    assert np.array_equal(noisy[:, :160], image[:, :160])
    assert np.std(noisy[:, 160:] - image[:, 160:]) == pytest.approx(20.0, rel=0.02)


class TwoBoxDetector:
    """Sees one box in the left half and one in the right, whatever the frame."""

    def detect(self, rgb):
        w = rgb.shape[1]
        return np.array([[10.0, 10.0, 30.0, 30.0, 0.9], [w - 30.0, 10.0, w - 10.0, 30.0, 0.8]])


def test_false_positives_count_every_box_on_renders_without_the_diver_and_those_of_the_weak_half():
    for region in ("left_half", "right_half"):
        out = calibrate.measure_false_positives(TwoBoxDetector(), region, calibrate.blur_noise_rungs([(1, 8)]), 3, 5)
        assert out == [{"camera": {"fog_blur_sigma_px": 1.0, "fog_noise_std_dn": 8.0}, "frames": 3,
                        "false_positives_per_frame": 2.0, "in_weak_half_per_frame": 1.0}]


def test_the_cnn_makes_up_boxes_in_a_noisy_half_and_none_in_clear_water():
    """The finding of results/study3/WEAKNESS.md (false positives): the shipped CNN on 20 renders without the diver
    makes up no box in clear water and many over a half with blur 8 px and noise 64 levels."""
    from services.detector.cnn import CnnDetector

    cnn = CnnDetector()
    clear, noisy = (calibrate.measure_false_positives(cnn, "left_half", rungs, 20, calibrate.FALSE_POSITIVE_SEED0)[0]
                    for rungs in (calibrate.blur_noise_rungs([(0, 0)]), calibrate.blur_noise_rungs([(8, 64)])))
    assert clear["false_positives_per_frame"] <= 0.1
    assert noisy["in_weak_half_per_frame"] >= 5.0 and noisy["in_weak_half_per_frame"] == noisy["false_positives_per_frame"]


def test_the_iou_model_trained_on_degraded_frames_makes_up_no_box_in_the_same_noisy_half():
    """The fifth ladder's finding (results/study3/WEAKNESS.md): the IoU model, trained on frames with blur and noise,
    makes up (almost) no box on the renders where the shipped CNN sees many."""
    from services.detector import IOU_WEIGHTS
    from services.detector.cnn import CnnDetector

    iou = CnnDetector(IOU_WEIGHTS)
    noisy = calibrate.measure_false_positives(iou, "left_half", calibrate.blur_noise_rungs([(8, 64)]), 20,
                                              calibrate.FALSE_POSITIVE_SEED0)[0]
    assert noisy["false_positives_per_frame"] <= 0.1


@pytest.mark.parametrize("modes", [["--by-centre-distance", "--banded-table"], ["--banded-table", "--false-positives", "5"]])
def test_two_measurements_at_once_are_refused_in_one_line_before_anything_renders(modes, capsys):
    with pytest.raises(SystemExit) as end:
        calibrate.main(["--weakness", "left_half", "--blur-noise", "8", "64", *modes, "--out", "/nonexistent/x.json"])
    assert end.value.code == 2 and "different measurements: give one" in capsys.readouterr().err
