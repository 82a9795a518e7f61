"""The committed CNN weights on freshly rendered frames; offline pre-training from a log; the video recorder."""
import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT
from tests.replay.harness import LOGS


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


def test_pretrain_from_a_recorded_log(tmp_path):
    out = subprocess.run([sys.executable, "-m", "research.dqn.pretrain", str(LOGS / "sim_oracle.lcmlog"), "--out",
                          str(tmp_path / "pre.pt"), "--steps", "50", "--history", "5"], cwd=ROOT, capture_output=True,
                         text=True, timeout=300, check=True)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert 100 <= r["transitions"] <= 150  # one per logged frame after the first, while the target was seen
    from services.dqn.agent import DoubleDqnAgent
    payload = DoubleDqnAgent.read_checkpoint(tmp_path / "pre.pt")
    assert payload["meta"]["history"] == 5 and payload["updates"] == 50


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_record_video_from_a_log(tmp_path, suffix):
    out = tmp_path / f"run{suffix}"
    subprocess.run([sys.executable, "-m", "services.tools.record_video", str(LOGS / "sim_render_jpeg.lcmlog"),
                    "--out", str(out)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    assert out.stat().st_size > 10_000
    if suffix == ".gif":
        from PIL import Image
        assert Image.open(out).n_frames == 40
