"""The message set: regenerating gives byte-identical files; every type follows the conventions."""
import filecmp
import re
import subprocess
import sys
from pathlib import Path

import pytest

import aquatrack
from services.runtime.channels import CHANNELS, MESSAGE_TYPES, decode_any
from tests.conftest import ROOT

LCM_DIR = ROOT / "lcmtypes"
LCM_FILES = sorted(LCM_DIR.glob("*.lcm"))
NESTED_ONLY = {"detection_t", "track_t"}  # travel only inside a list message that has utime


def test_regeneration_is_byte_identical(tmp_path):
    gen = Path(sys.executable).parent / "lcm-gen"
    subprocess.run([str(LCM_DIR / "generate.sh"), str(tmp_path)], check=True, env={"LCM_GEN": str(gen), "PATH": "/usr/bin:/bin"})
    fresh = sorted(p.name for p in (tmp_path / "aquatrack").glob("*.py"))
    committed = sorted(p.name for p in (LCM_DIR / "aquatrack").glob("*.py"))
    assert fresh == committed
    match, mismatch, errors = filecmp.cmpfiles(tmp_path / "aquatrack", LCM_DIR / "aquatrack", fresh, shallow=False)
    assert mismatch == [] and errors == []


@pytest.mark.parametrize("path", LCM_FILES, ids=lambda p: p.stem)
def test_conventions(path):
    text = path.read_text()
    body = text[text.index("{") + 1:text.rindex("}")]
    lines = [ln.strip() for ln in body.splitlines() if ln.strip()]
    fields = [(i, ln) for i, ln in enumerate(lines) if not ln.startswith("//") and not ln.startswith("const")]
    assert fields, path
    if path.stem not in NESTED_ONLY:
        assert re.match(r"int64_t\s+utime\s*;", fields[0][1]), f"{path.name}: first field must be int64_t utime"
    for i, ln in fields:
        assert i > 0 and lines[i - 1].startswith("//"), f"{path.name}: field without a unit comment: {ln}"
        assert "[" in lines[i - 1], f"{path.name}: comment of {ln} gives no unit in [brackets]"


def test_frame_derived_messages_carry_frame_seq():
    for name in ("image_t", "detection_list_t", "track_list_t", "rate_cmd_t", "speed_cmd_t", "robot_cmd_t",
                 "mux_status_t", "sim_tick_t", "learner_stats_t"):
        assert "frame_seq" in getattr(aquatrack, name).__slots__, name


def test_every_channel_type_round_trips_and_decodes_by_fingerprint():
    for spec in CHANNELS.values():
        msg = spec.msg_type()
        msg.utime = 1234567
        data = msg.encode()
        assert spec.msg_type.decode(data).utime == 1234567
        assert type(decode_any(data)) is spec.msg_type
    assert len(MESSAGE_TYPES) == len(LCM_FILES)


def test_nested_list_round_trip_keeps_values():
    msg = aquatrack.track_list_t()
    t = aquatrack.track_t()
    t.id, t.state, t.rate = 7, [0.25, -0.5, 0.0625, 0.75, 0.875], [0.0] * 5
    msg.tracks, msg.num_tracks, msg.target_id = [t], 1, 7
    back = aquatrack.track_list_t.decode(msg.encode())
    assert back.tracks[0].id == 7 and list(back.tracks[0].state) == [0.25, -0.5, 0.0625, 0.75, 0.875]
