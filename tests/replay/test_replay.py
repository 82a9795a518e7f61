"""One replay test per service (the camera has no bus inputs), and one through the real lcm-logplayer."""
import signal
import subprocess
import sys
import time
from pathlib import Path

import lcm
import pytest

from services.runtime import channels as ch
from services.runtime.bus import Bus
from tests.helpers import start_service, wait_heartbeat
from tests.replay.harness import LOGS, check, replay

ORACLE_LOG = LOGS / "sim_oracle.lcmlog"
RENDER_LOG = LOGS / "sim_render_jpeg.lcmlog"

CASES = {
    # name: (service, log, argv, rtol, atol[, inputs])
    "sim": ("sim", ORACLE_LOG, ["--scenario", "random", "--seed", "0", "--mode", "oracle"], 1e-6, 1e-7),
    "detector_oracle": ("detector", ORACLE_LOG, ["--backend", "oracle"], 1e-6, 1e-6),
    "detector_cnn": ("detector", RENDER_LOG, ["--backend", "cnn"], 1e-3, 1e-3),
    "detector_color": ("detector", RENDER_LOG, ["--backend", "color"], 1e-6, 1e-6),
    "pid": ("pid", ORACLE_LOG, [], 1e-6, 1e-7),
    "spiral": ("spiral", ORACLE_LOG, [], 1e-6, 1e-7),
    "dqn": ("dqn", ORACLE_LOG, ["--training", "false", "--seed", "0", "--threads", "1"], 1e-4, 1e-5),
    "mux": ("mux", ORACLE_LOG, ["--mode", "shared", "--seed", "0"], 1e-6, 1e-7),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_replay_matches_reference(case, regen_replay):
    service, log, argv, rtol, atol, *inputs = CASES[case]
    outputs = replay(service, log, argv, *inputs)
    assert outputs, f"{service} published nothing on the replayed log"
    check(case, outputs, regen_replay, rtol, atol)


def test_replay_is_repeatable():
    a = replay("mux", ORACLE_LOG, ["--mode", "shared", "--seed", "3"])
    b = replay("mux", ORACLE_LOG, ["--mode", "shared", "--seed", "3"])
    def same_sender(outputs):  # each run is a new sender: its random sender_id differs, nothing else may
        return [(name, {k: v for k, v in msg.items() if k != "sender_id"}) for name, msg in outputs]

    assert same_sender(a) == same_sender(b) and len(a) > 100


def test_logplayer_into_running_detector_and_mux(udpm_url):
    frames = sum(1 for ev in lcm.EventLog(str(ORACLE_LOG), "r") if ev.channel == ch.ORACLE_DETECTIONS)
    bus = Bus(udpm_url)
    tracks, cmds = [], []
    bus.subscribe(ch.TRACKS, tracks.append)
    bus.subscribe(ch.ROBOT_CMD, lambda m: cmds.append(m) if m.frame_seq >= 0 else None)
    detector = start_service("services.detector", udpm_url, "--backend", "oracle")
    mux = start_service("services.mux", udpm_url, "--mode", "pid_only", "--input-wait-s", "0.05")
    try:
        for name in ("detector", "mux"):
            assert wait_heartbeat(bus, name, 30) is not None
        # the detector makes TRACKS itself; the mux gets the logged PID outputs and depth
        player = subprocess.Popen([str(Path(sys.executable).parent / "lcm-logplayer"), "-s", "2", "-l", udpm_url,
                                   "-e", "^(ORACLE_DETECTIONS|PID_RATE|PID_SPEED|SPIRAL_RATE|DEPTH)$", str(ORACLE_LOG)])
        deadline = time.monotonic() + 60
        while player.poll() is None and time.monotonic() < deadline:
            bus.handle(0.05)
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            bus.handle(0.05)
    finally:
        for p in (detector, mux):
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=5)
    assert len(tracks) == frames
    assert [t.frame_seq for t in tracks] == sorted(t.frame_seq for t in tracks)
    assert len(cmds) >= 0.9 * frames
