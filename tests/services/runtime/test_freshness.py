"""Frame order and freshness by hand: forward only, plausible leaps, restarts, stale backlogs."""
import pytest

from services.runtime.errors import InputError
from services.runtime.freshness import MAX_LEAP_S, FrameOrder

US = 1_000_000


def test_frames_must_move_forward_and_a_forged_leap_is_refused():
    order = FrameOrder()
    order.check(10, 10 * 40_000, 0.0)
    with pytest.raises(InputError, match="not newer"):
        order.check(10, 10 * 40_000, 0.01)  # a duplicate
    with pytest.raises(InputError, match="not newer"):
        order.check(9, 9 * 40_000, 0.02)  # one frame late
    with pytest.raises(InputError, match="leaps ahead"):
        order.check(11, int((MAX_LEAP_S + 1) * US), 0.03)  # utime from far in the future
    with pytest.raises(InputError, match="leaps ahead"):
        order.check(100_000, 11 * 40_000, 0.03)
    order.check(11, 11 * 40_000, 0.04)  # the genuine next frame still passes after the forgeries


def test_a_restarted_source_starts_a_new_time_base():
    order = FrameOrder()
    order.check(5000, 5000 * 40_000, 0.0)
    order.check(0, 0, 0.1)  # far behind in frames and time: a restart
    order.check(1, 40_000, 0.14)
    with pytest.raises(InputError):
        order.check(4990, 4990 * 40_000, 0.2)  # the old stream's late frames do not come back


def test_in_realtime_a_backlog_after_a_hang_is_stale_but_slow_clocks_pass():
    order = FrameOrder(max_lag_s=0.2)
    for k in range(50):  # 25 Hz, arriving on time
        order.check(k, k * 40_000, k * 0.04)
    # the consumer hung 3 s; frames 50..124 are queued and arrive in a burst at t = 5.0 s
    dropped = 0
    for k in range(50, 125):
        try:
            order.check(k, k * 40_000, 5.0 + (k - 50) * 0.0005)
        except InputError as exc:
            assert "stale" in str(exc)
            dropped += 1
    # all older than 0.2 s plus the 10% slip of the 3 s hang: frames 50..112 (lags 3.0 down to 0.54 s)
    assert dropped >= 60
    slow = FrameOrder(max_lag_s=0.2)
    for k in range(2000):  # a source whose clock runs at 92% of real time: never refused
        slow.check(k, k * 40_000, k * 0.04 / 0.92)


def test_after_a_hung_detector_resumes_no_command_from_old_frames_reaches_the_robot(udpm_url, tmp_path):
    """Realtime stack; the detector is stopped (SIGSTOP) for 3 s, then resumes with 75 frames queued:
    the frames older than the bound are dropped, so no ROBOT_CMD after it resumes is computed from a
    frame more than about half a second older than the simulator's newest."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from services.runtime import channels as ch
    from services.runtime.bus import Bus
    from tests.conftest import ROOT

    bus = Bus(udpm_url)
    state = {"tick": None, "detector": None, "ages": [], "resumed": None}

    def on_tick(msg):
        state["tick"] = msg.frame_seq

    def on_cmd(msg):
        if state["resumed"] is not None and state["tick"] is not None and msg.frame_seq >= 0:
            state["ages"].append(state["tick"] - msg.frame_seq)

    bus.subscribe(ch.SIM_TICK, on_tick)
    bus.subscribe(ch.ROBOT_CMD, on_cmd)
    bus.subscribe(ch.HEARTBEAT, lambda hb: state.update(detector=hb.pid) if hb.service == "detector" else None)
    proc = subprocess.Popen([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--mode", "pid_only",
                             "--policy", "none", "--clock", "realtime", "--frames", "100000", "--quiet",
                             "--no-record", "--watchdog-s", "0", "--report-dir", str(tmp_path)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (state["detector"] is None or state["tick"] is None):
            bus.handle(0.1)
        assert state["detector"] is not None
        end = time.monotonic() + 2.0
        while time.monotonic() < end:
            bus.handle(0.05)
        os.kill(state["detector"], signal.SIGSTOP)
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            bus.handle(0.05)
        os.kill(state["detector"], signal.SIGCONT)
        state["resumed"] = time.monotonic()
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            bus.handle(0.05)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
    assert len(state["ages"]) > 20  # commands flowed again after the resume
    assert max(state["ages"]) <= 15, sorted(state["ages"])[-10:]  # 0.6 s: the 0.2 s bound + slip + pipeline
