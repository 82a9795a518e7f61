"""Detector core: bad input counted and skipped, target selection, colour baseline, ONNX decoding."""
import math

import numpy as np
import pytest

import aquatrack
from services.detector.backends import ColorDetector, OnnxYoloDetector
from services.detector.core import DetectorConfig, DetectorCore, pixel_state
from services.detector.sort import SortConfig, box_from
from services.runtime.errors import InputError
from services.runtime.messages import decode_image, image_message
from services.runtime.modelfile import ModelFileError


def image_msg(rgb, encoding=aquatrack.image_t.ENCODING_RGB8, seq=0):
    return image_message(rgb, seq * 40_000, seq, 95 if encoding == aquatrack.image_t.ENCODING_JPEG else None)


def scene(box=(140, 100, 200, 130)):
    rgb = np.zeros((240, 320, 3), np.uint8)
    rgb[:] = (20, 85, 110)
    x1, y1, x2, y2 = box
    rgb[y1:y2, x1:x2] = (230, 140, 30)
    return rgb


def test_bad_images_raise_input_error():
    with pytest.raises(InputError, match="expected 320x240"):
        decode_image(image_msg(np.zeros((120, 160, 3), np.uint8)), 320, 240)
    msg = image_msg(scene())
    msg.data = msg.data[:-10]
    msg.data_size = len(msg.data)
    with pytest.raises(InputError, match="bytes, expected"):
        decode_image(msg, 320, 240)
    bad_jpeg = image_msg(scene(), aquatrack.image_t.ENCODING_JPEG)
    bad_jpeg.data = b"\xff\xd8" + bytes(100)
    bad_jpeg.data_size = len(bad_jpeg.data)
    with pytest.raises(InputError, match="corrupt JPEG"):
        decode_image(bad_jpeg, 320, 240)
    empty = image_msg(scene())
    empty.data, empty.data_size = b"", 0
    with pytest.raises(InputError, match="empty"):
        decode_image(empty, 320, 240)
    ok = decode_image(image_msg(scene(), aquatrack.image_t.ENCODING_JPEG), 320, 240)
    assert ok.shape == (240, 320, 3)


def test_colour_detector_finds_the_suit_box():
    dets = ColorDetector().detect(scene((140, 100, 200, 130)))
    assert len(dets) == 1
    np.testing.assert_allclose(dets[0, :4], [140, 100, 200, 130])
    assert 0.5 < dets[0, 4] <= 1.0


def detections_msg(boxes, seq):
    msg = aquatrack.detection_list_t()
    msg.utime, msg.frame_seq, msg.image_width, msg.image_height = seq * 40_000, seq, 320, 240
    for b in boxes:
        d = aquatrack.detection_t()
        d.x1, d.y1, d.x2, d.y2, d.confidence = b
        msg.detections.append(d)
    msg.num_detections = len(boxes)
    return msg


def test_nan_and_inverted_boxes_are_skipped_and_counted():
    core = DetectorCore(DetectorConfig(), SortConfig())
    dets, tracks = core.step_detections(detections_msg([(10, 10, 5, 40, 0.9), (math.nan, 1, 2, 3, 0.9),
                                                        (100, 100, 140, 130, 0.9)], 0))
    assert core.skipped_boxes == 2 and dets.num_detections == 1
    assert tracks.num_tracks == 1 and not tracks.target_lost


def test_target_kept_while_its_track_lives_then_best_then_lost():
    core = DetectorCore(DetectorConfig(), SortConfig(max_age=2))
    small, big = (20, 20, 40, 40, 0.9), (150, 100, 250, 180, 0.9)
    for k in range(4):  # only the small one at first: it becomes the target
        _, tracks = core.step_detections(detections_msg([small], k))
    target = tracks.target_id
    for k in range(4, 8):  # a bigger, more confident one appears: the target stays
        _, tracks = core.step_detections(detections_msg([small, big], k))
        assert tracks.target_id == target
    xc, yc, area, ratio, conf = tracks.target_state
    assert (xc, yc) == pytest.approx(((30 - 160) / 160, (30 - 120) / 120), abs=0.02)
    assert area == pytest.approx(400 / (320 * 240), rel=0.05) and conf == pytest.approx(0.9, abs=0.02)
    for k in range(8, 12):  # the small one vanishes: after max_age its track dies, the big one is picked
        _, tracks = core.step_detections(detections_msg([big], k))
    assert tracks.target_id != target and not tracks.target_lost
    for k in range(12, 16):
        _, tracks = core.step_detections(detections_msg([], k))
    assert tracks.target_lost and tracks.target_id == -1 and tracks.frames_lost >= 1


def test_pixel_state_inverts_the_normalised_track_state():
    """A still box tracked for a few frames: the published state, mapped back to pixels, gives the box
    again (by hand: 40 x 30 px centred at (120, 115)), and the target's pixel box from the filter."""
    core = DetectorCore(DetectorConfig(), SortConfig())
    for k in range(5):
        _, tracks = core.step_detections(detections_msg([(100, 100, 140, 130, 0.9)], k))
    box = box_from(pixel_state(tracks.target_state, tracks.image_width, tracks.image_height))
    assert box == pytest.approx([100, 100, 140, 130], abs=0.5)
    assert box == pytest.approx(tracks.target_box, abs=1e-3)


@pytest.mark.parametrize("layout", ["v5", "v8"])
def test_onnx_yolo_decodes_both_layouts_with_nms(tmp_path, layout):
    torch = pytest.importorskip("torch")
    pytest.importorskip("onnx")

    class FixedYolo(torch.nn.Module):
        """Outputs fixed predictions (in 64x64 network pixels) whatever the input: two overlapping
        boxes of class 0 (NMS keeps the stronger), one box of class 1, one below threshold."""

        def forward(self, x):
            rows = torch.tensor([[32.0, 32.0, 20.0, 10.0, 0.9, 0.95, 0.05],
                                 [33.0, 32.0, 20.0, 10.0, 0.8, 0.90, 0.10],
                                 [10.0, 50.0, 8.0, 8.0, 0.9, 0.10, 0.90],
                                 [50.0, 10.0, 8.0, 8.0, 0.1, 0.90, 0.10]])
            rows = torch.cat([rows, torch.zeros(12, 7)])  # more anchors than fields, as in real models
            if layout == "v8":  # [4 + C, N], class scores already include objectness
                rows = torch.cat([rows[:, :4], rows[:, 4:5] * rows[:, 5:]], dim=1).T
            out = rows.unsqueeze(0)
            return out + 0.0 * x.mean()

    path = tmp_path / f"yolo_{layout}.onnx"
    torch.onnx.export(FixedYolo(), torch.zeros(1, 3, 64, 64), str(path), opset_version=12, dynamo=False)
    from services.detector.backends import YoloConfig

    det = OnnxYoloDetector(YoloConfig(yolo_model=str(path), yolo_input_size=64, yolo_class_id=0))
    # a 128x64 image letterboxes into 64x64 with scale 0.5 and 16 px of padding on top
    out = det.detect(np.zeros((64, 128, 3), np.uint8))
    assert out.shape == (1, 5)
    np.testing.assert_allclose(out[0, :4], [(22 - 0) / 0.5, (27 - 16) / 0.5, (42 - 0) / 0.5, (37 - 16) / 0.5], atol=1e-4)
    assert out[0, 4] == pytest.approx(0.9 * 0.95, rel=1e-5)
    with pytest.raises(ModelFileError, match="YOLO ONNX model not found"):
        OnnxYoloDetector(YoloConfig(yolo_model=str(tmp_path / "missing.onnx")))
