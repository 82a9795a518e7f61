"""The committed CNN weights on freshly rendered frames; missing or corrupt weights are one-line errors."""
import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT


def test_committed_cnn_weights_on_a_fresh_seed():
    out = subprocess.run([sys.executable, "-m", "research.detector.evaluate", "--frames", "200", "--seed", "4242"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["precision"] >= 0.95 and r["recall"] >= 0.95, r
    assert r["mean_iou"] >= 0.80, r
    assert r["mean_confidence_fog"] < r["mean_confidence_clear"], r
    assert r["true_positives"] >= 150  # most frames hold the diver


def test_missing_or_corrupt_cnn_weights_are_clear_errors(tmp_path):
    from services.detector.cnn import load_weights
    from services.runtime.modelfile import ModelFileError

    with pytest.raises(ModelFileError, match="CNN weights not found"):
        load_weights(tmp_path / "none.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="corrupt or incompatible CNN weights"):
        load_weights(bad)


def test_the_box_threshold_decides_which_faint_boxes_are_reported_and_bounds_their_confidence():
    """A hand-made map: a strong blob (0.9) and a faint one (0.4). At 0.5 only the strong one is a box; at
    the tracker's 0.3 (the study's CnnConfig) the faint one too, with confidence its mean 0.4."""
    import numpy as np

    from services.detector.backends import CnnConfig
    from services.detector.cnn import boxes_from_probability

    prob = np.zeros((40, 60))
    prob[5:15, 5:20] = 0.9
    prob[20:30, 30:50] = 0.4
    strict = boxes_from_probability(prob, CnnConfig().cnn_threshold, CnnConfig().cnn_min_area_px)
    assert len(strict) == 1 and strict[0].tolist() == pytest.approx([5, 5, 20, 15, 0.9], rel=1e-6)
    loose = boxes_from_probability(prob, 0.3, CnnConfig().cnn_min_area_px)
    assert sorted(loose[:, 4].tolist()) == pytest.approx([0.4, 0.9], rel=1e-6)
    assert loose[np.argmin(loose[:, 4]), :4].tolist() == [30, 20, 50, 30]


def test_the_detector_service_takes_the_cnn_threshold_flag():
    from services.detector.__main__ import build_parser

    assert build_parser().parse_args(["--cnn-threshold", "0.3"]).cnn_threshold == 0.3
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--cnn-threshold", "-1"])


def test_a_score_map_sets_the_confidence_while_the_mask_sets_the_box():
    """With a quality map, the box comes from the mask and its confidence is the quality map's mean over it."""
    import numpy as np

    from services.detector.cnn import boxes_from_probability

    prob = np.zeros((40, 60))
    prob[5:15, 5:20] = 0.9
    score = np.zeros((40, 60))
    score[5:10, 5:20], score[10:15, 5:20] = 0.2, 0.6  # mean over the box: 0.4
    score[30:35, 40:50] = 1.0  # outside the mask: no box of its own
    boxes = boxes_from_probability(prob, 0.5, 10, score)
    assert boxes.tolist() == [pytest.approx([5, 5, 20, 15, 0.4], rel=1e-6)]


def test_a_model_with_a_quality_head_round_trips_and_reports_its_quality_as_confidence(tmp_path):
    """A DiverNet whose last layer is set by hand: mask logit +8 everywhere (one box, the whole frame), quality
    logit c everywhere: the box's confidence is sigmoid(c), not the mask's probability."""
    import math

    import numpy as np
    import torch

    from services.detector.cnn import CnnDetector, DiverNet, load_weights, save_weights

    model = DiverNet(width=4, quality=True)
    c = -0.7
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.copy_(torch.tensor([8.0, c]))
    path = tmp_path / "q.pt"
    save_weights(model, path, {"command": "test"})
    assert load_weights(path).quality
    boxes = CnnDetector(path).detect(np.zeros((48, 64, 3), np.uint8))
    assert len(boxes) == 1 and boxes[0, :4].tolist() == [0, 0, 64, 48]
    assert boxes[0, 4] == pytest.approx(1 / (1 + math.exp(-c)), rel=1e-3)  # float16 weights on disk


@pytest.mark.parametrize("c, boxes", [(-0.7, 0), (0.7, 1)])
def test_boxes_from_the_quality_map_exist_only_where_the_quality_passes_the_threshold(tmp_path, c, boxes):
    """--cnn-boxes-from quality: the mask is sure everywhere (+8), the quality is sigmoid(c) = 0.33 or 0.67: at the
    threshold 0.5 there is no box, or one whose confidence is that quality, as a YOLO box passes by its confidence."""
    import math

    import numpy as np
    import torch

    from services.detector.backends import CnnConfig
    from services.detector.cnn import CnnDetector, DiverNet, save_weights

    model = DiverNet(width=4, quality=True)
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.copy_(torch.tensor([8.0, c]))
    save_weights(model, tmp_path / "q.pt", {"command": "test"})
    found = CnnDetector(tmp_path / "q.pt", CnnConfig(cnn_boxes_from="quality")).detect(np.zeros((48, 64, 3), np.uint8))
    assert len(found) == boxes
    if boxes:
        assert found[0, 4] == pytest.approx(1 / (1 + math.exp(-c)), rel=1e-3)


def test_boxes_from_quality_on_a_model_without_the_head_is_a_clear_error():
    from services.detector import DEFAULT_WEIGHTS
    from services.detector.backends import CnnConfig
    from services.detector.cnn import CnnDetector
    from services.runtime.modelfile import ModelFileError

    with pytest.raises(ModelFileError, match="needs a model with a quality head"):
        CnnDetector(DEFAULT_WEIGHTS, CnnConfig(cnn_boxes_from="quality"))


def test_committed_iou_model_finds_the_diver_as_well_as_the_shipped_one():
    """The second committed model (diver_cnn_iou.pt) on a fresh seed, with the shipped model's bar; its confidence
    falls in fog."""
    from services.detector import IOU_WEIGHTS

    out = subprocess.run([sys.executable, "-m", "research.detector.evaluate", "--frames", "200", "--seed", "4242",
                          "--weights", str(IOU_WEIGHTS)],
                         cwd=ROOT, capture_output=True, text=True, timeout=600, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["precision"] >= 0.95 and r["recall"] >= 0.95 and r["mean_iou"] >= 0.80, r
    assert r["mean_confidence_fog"] < r["mean_confidence_clear"], r


def test_committed_biased_model_is_less_sure_of_a_fogged_diver_than_the_iou_model():
    """The third committed model (diver_cnn_biased.pt), trained as the IoU model but with half the degraded divers
    unlabelled, on a fresh seed: it still finds the diver, and its confidence falls further in fog than the IoU
    model's on the same frames (results/study3/WEAKNESS.md, the biased-data ladder)."""
    from research.detector.evaluate import evaluate
    from services.detector import BIASED_WEIGHTS, IOU_WEIGHTS
    from services.detector.cnn import CnnDetector

    biased, iou = (evaluate(CnnDetector(w), 120, 4243) for w in (BIASED_WEIGHTS, IOU_WEIGHTS))
    assert biased["precision"] >= 0.95 and biased["recall"] >= 0.95, biased
    ratio = {name: r["mean_confidence_fog"] / r["mean_confidence_clear"] for name, r in (("biased", biased), ("iou", iou))}
    assert ratio["biased"] < ratio["iou"], ratio
