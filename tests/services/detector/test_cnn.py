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
