"""The simulator service on the isolated bus: lockstep with a scripted command publisher."""
import signal
import time

import aquatrack
from services.runtime import channels as ch
from services.runtime.bus import Bus
from tests.helpers import start_service


def test_lockstep_run_completes_every_frame_without_skipping(udpm_url):
    frames = 300
    bus = Bus(udpm_url)
    ticks, states = [], []

    def on_tick(tick):
        ticks.append(tick)
        cmd = aquatrack.robot_cmd_t()
        cmd.utime, cmd.frame_seq, cmd.speed_m_s, cmd.yaw_rate_rad_s = tick.utime, tick.frame_seq, 0.5, 0.2
        bus.publish(ch.ROBOT_CMD, cmd)

    bus.subscribe(ch.SIM_TICK, on_tick)
    bus.subscribe(ch.ROBOT_STATE, states.append)
    sim = start_service("services.sim", udpm_url, "--max-frames", str(frames), "--mode", "oracle",
                        "--scenario", "straight", "--lockstep-timeout-s", "2.0")
    try:
        deadline = time.monotonic() + 60
        while sim.poll() is None and time.monotonic() < deadline:
            bus.handle(0.05)
        while bus.handle(0.05):
            pass
        assert sim.wait(timeout=5) == 0, sim.stdout.read()
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
            sim.wait(timeout=5)
    assert [t.frame_seq for t in ticks] == list(range(frames))
    assert ticks[-1].lockstep_timeouts == 0
    # simulated time advances exactly one camera period per frame
    assert [t.utime for t in ticks] == [k * 40_000 for k in range(frames)]
    assert ticks[-1].real_time_factor > 1.0  # lockstep runs faster than real time
    # the commands were applied: the robot turned right (yaw falls) after the actuation delay
    assert states[-1].rpy_rad[2] < -0.5
