"""The CNN trainer's box-quality targets (YOLOv7's objectness: the IoU of the predicted box) and its flips."""
import numpy as np
import pytest
import torch

from research.detector.dataset import DEGRADE_MAX_BLUR_PX, DEGRADE_MAX_NOISE_DN, degraded_camera, render_samples
from research.detector.train_cnn import augment, build_dataset, quality_targets
from sim.params import CameraParams


def test_quality_targets_are_the_iou_of_the_inference_box_over_the_diver_pixels():
    """Frame 0: the mask is sure everywhere, so the inference box is the whole 40 x 40 frame; the true box is its
    left half, IoU 1/2 by hand. Frame 1: the mask is sure nowhere (no box): 0. Frame 2: no diver in view: 0."""
    logits = torch.stack([torch.full((1, 10, 10), 10.0), torch.full((1, 10, 10), -10.0), torch.full((1, 10, 10), 10.0)])
    masks = torch.zeros(3, 1, 10, 10)
    masks[:, :, 2:6, 1:4] = 1.0
    masks[0, 0, 7, 7] = 0.4  # a fringe pixel below 0.5: not a diver pixel
    boxes = torch.tensor([[0.0, 0.0, 20.0, 40.0], [0.0, 0.0, 20.0, 40.0], [np.nan] * 4])
    target = quality_targets(logits, masks, boxes, (40, 40))
    assert target.shape == masks.shape
    assert target[0, 0, 2:6, 1:4].flatten().tolist() == pytest.approx([0.5] * 12, rel=1e-6)
    assert float(target[0].sum()) == pytest.approx(0.5 * 12, rel=1e-6)  # nothing off the diver pixels
    assert float(target[1:].abs().sum()) == 0.0


def test_a_flip_moves_the_true_box_with_the_mask():
    images = torch.zeros(32, 240, 320, 3, dtype=torch.uint8)
    masks = torch.zeros(32, 1, 60, 80)
    masks[:, :, 10:20, 5:15] = 1.0  # full-resolution box x 20..60, y 40..80
    boxes = torch.tensor([[20.0, 40.0, 60.0, 80.0]]).repeat(32, 1)
    _, m, b = augment(images, masks, boxes, torch.Generator().manual_seed(3))
    flipped = m[:, 0, 15, 70] == 1.0
    assert 0 < int(flipped.sum()) < 32  # some frames flipped, some not
    assert b[flipped].tolist() == [[260.0, 40.0, 300.0, 80.0]] * int(flipped.sum())
    assert b[~flipped].tolist() == [[20.0, 40.0, 60.0, 80.0]] * int((~flipped).sum())


def test_degraded_frames_weaken_a_half_within_the_ladders_ranges():
    rng = np.random.default_rng(5)
    draws = [degraded_camera(rng, CameraParams()) for _ in range(3000)]
    regions = [d.fog_region for d in draws]
    assert set(regions) == {"none", "left_half", "right_half"}
    assert regions.count("none") / len(regions) == pytest.approx(1 / 3, abs=0.04)  # 4 sigma of 3000 draws
    weak = [d for d in draws if d.fog_region != "none"]
    assert all(0 <= d.fog_blur_sigma_px <= DEGRADE_MAX_BLUR_PX and 0 <= d.fog_noise_std_dn <= DEGRADE_MAX_NOISE_DN
               for d in weak)
    assert np.mean([d.fog_blur_sigma_px == 0 for d in weak]) == pytest.approx(1 / 3, abs=0.05)
    assert np.mean([d.fog_noise_std_dn == 0 for d in weak]) == pytest.approx(1 / 3, abs=0.05)
    assert all(d == CameraParams() for d in draws if d.fog_region == "none")


def test_the_biased_annotator_drops_only_degraded_divers_and_leaves_the_frames_alone():
    frames, seed = 80, 3
    samples = list(render_samples(frames, seed, degrade=True))
    degraded = np.array([s.degraded for s in samples])
    in_view = np.array([s.box is not None for s in samples])
    assert degraded.any() and (in_view & ~degraded).any()
    for s in samples:  # degraded: the box centre in a half that has blur or noise (FOG_REGIONS: left_half = x < W/2)
        region, width = s.camera.fog_region, s.camera.width_px
        centre = None if s.box is None else (s.box[0] + s.box[2]) / 2
        weakened = region in ("left_half", "right_half") and (s.camera.fog_blur_sigma_px > 0 or s.camera.fog_noise_std_dn > 0)
        in_it = centre is not None and (centre < width / 2 if region == "left_half" else centre >= width / 2)
        assert s.degraded == (weakened and in_it), (region, centre)
    rgb = np.stack([s.rgb for s in samples])
    for p in (0.0, 0.5, 1.0):
        images, masks, boxes, dropped = build_dataset(frames, seed, degrade=True, annotation_miss=p)
        assert np.array_equal(images.numpy(), rgb)  # the annotator's draws do not move the frames'
        labelled = ~torch.isnan(boxes[:, 0]).numpy()
        lost = in_view & ~labelled
        assert not (lost & ~degraded).any()  # only degraded divers lose their label ...
        assert dropped == lost.sum()
        assert not masks[torch.from_numpy(lost)].any()  # ... and then all of it: a frame without a diver
        assert masks[torch.from_numpy(labelled)].flatten(1).amax(1).min() > 0
        if p == 0.0:
            assert dropped == 0
        if p == 1.0:
            assert np.array_equal(lost, degraded)


@pytest.mark.parametrize("argv, says", [(["--annotation-miss", "1.5"], "a probability, in [0, 1]"),
                                        (["--annotation-miss", "0.5"], "it needs --degrade")])
def test_a_bad_annotation_miss_is_one_line_before_anything_renders(argv, says, capsys):
    from research.detector.train_cnn import main

    with pytest.raises(SystemExit) as end:
        main([*argv, "--out", "/nonexistent/x.pt"])
    err = capsys.readouterr().err.strip().splitlines()
    assert end.value.code == 2 and len(err) == 1 and says in err[0], err
