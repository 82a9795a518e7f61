"""Model files are checked on load: a checksum beside each file and a finiteness check; a bad file gives
one line naming it and the problem, exit 2, no traceback."""
import shutil
import subprocess
import sys

import pytest
import torch

from services.detector.cnn import DEFAULT_WEIGHTS, load_weights
from services.dqn.config import shipped_policy
from services.runtime.modelfile import ModelFileError, checksum_path, sha256_of
from tests.conftest import ROOT

POLICY = shipped_policy(20)


def copy_with_checksum(src, dst):
    shutil.copy(src, dst)
    shutil.copy(checksum_path(src), checksum_path(dst))
    return dst


def flip_a_bit(path, at_fraction=0.6):
    data = bytearray(path.read_bytes())
    data[int(len(data) * at_fraction)] ^= 0x10
    path.write_bytes(bytes(data))


def test_shipped_model_files_match_their_checksums():
    for path in [shipped_policy(h) for h in (5, 10, 20, 30)] + [DEFAULT_WEIGHTS]:
        assert checksum_path(path).read_text().split()[0] == sha256_of(path), path


def test_bit_flipped_cnn_weights_are_refused(tmp_path):
    bad = copy_with_checksum(DEFAULT_WEIGHTS, tmp_path / "cnn.pt")
    load_weights(bad)  # the intact copy loads
    flip_a_bit(bad)
    with pytest.raises(ModelFileError, match="checksum mismatch"):
        load_weights(bad)


def test_non_finite_weights_without_a_checksum_are_refused(tmp_path):
    payload = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
    first = next(iter(payload["state"]))
    payload["state"][first] = payload["state"][first].clone()
    payload["state"][first].view(-1)[:61] = float("nan")
    bad = tmp_path / "nan.pt"
    torch.save(payload, bad)
    with pytest.raises(ModelFileError, match="61 of .* not finite"):
        load_weights(bad)


@pytest.mark.parametrize("damage", ["bit_flip", "truncated", "missing", "garbage"])
def test_a_bad_policy_ends_the_dqn_service_with_one_line(tmp_path, damage):
    path = tmp_path / "policy.pt"
    if damage != "missing":
        copy_with_checksum(POLICY, path)
    if damage == "bit_flip":
        flip_a_bit(path)
    elif damage == "truncated":
        path.write_bytes(path.read_bytes()[:5000])
        checksum_path(path).unlink()
    elif damage == "garbage":
        path.write_bytes(b"not a policy at all" * 100)
        checksum_path(path).unlink()
    res = subprocess.run([sys.executable, "-m", "services.dqn", "--lcm-url", "memq://", "--checkpoint", str(path),
                          "--duration-s", "5"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    # the service's own log lines (timestamped) aside, the error is one line
    lines = [line for line in res.stderr.splitlines() if line.strip() and not line[:4].isdigit()]
    assert len(lines) == 1 and str(path) in lines[0] and lines[0].startswith("dqn: "), res.stderr
    assert "Traceback" not in res.stderr
    expected = {"bit_flip": "checksum mismatch", "truncated": "not a readable", "missing": "not found",
                "garbage": "not a readable"}[damage]
    assert expected in lines[0]


def test_a_bit_flipped_cnn_file_ends_the_detector_with_one_line(tmp_path):
    bad = copy_with_checksum(DEFAULT_WEIGHTS, tmp_path / "cnn.pt")
    flip_a_bit(bad)
    res = subprocess.run([sys.executable, "-m", "services.detector", "--lcm-url", "memq://", "--backend", "cnn",
                          "--weights", str(bad), "--duration-s", "5"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("detector: ") and "checksum mismatch" in res.stderr
