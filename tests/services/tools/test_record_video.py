"""The video recorder draws the tracks on a recorded log."""
import subprocess
import sys

import pytest

from tests.conftest import ROOT
from tests.replay.harness import LOGS


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_record_video_from_a_log(tmp_path, suffix):
    out = tmp_path / f"run{suffix}"
    subprocess.run([sys.executable, "-m", "services.tools.record_video", str(LOGS / "sim_render_jpeg.lcmlog"),
                    "--out", str(out)], cwd=ROOT, check=True, capture_output=True, timeout=120)
    assert out.stat().st_size > 10_000
    if suffix == ".gif":
        from PIL import Image
        assert Image.open(out).n_frames == 40
