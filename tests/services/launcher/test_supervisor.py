"""The whole stack under the launcher: killing a service mid-run.

Realtime clock, so that times are wall times. Every service is killed in turn in one run; for each: the supervisor restarts it (a
new pid beats with restarts = 1, the report and the log show it), no robot command carries NaN, and the
command in effect at the robot is never older than 200 ms (the mux keeps publishing, and where the mux
itself is gone the robot's side stops on its 200 ms command timeout). Killing the DQN switches the
robot command to PID within 200 ms.
"""
import json
import math
import os
import signal
import subprocess
import sys
import time

import lcm

import aquatrack
from services.runtime import channels as ch
from services.runtime.bus import Bus
from tests.conftest import ROOT

S = aquatrack.mux_status_t


VICTIMS = ("sim", "detector", "pid", "dqn", "spiral", "mux")
"""Killed in this order, one every KILL_SPACING_S, in one run: the mux last, as the only one whose loss
stops the robot command (the robot side's timeout covers it)."""
KILL_SPACING_S = 4.0


def run_and_kill(udpm_url, tmp_path, victims, frames: int, kill_after_s: float = 4.0, mode: str = "shared"):
    """One realtime stack run; each victim is SIGKILLed in turn, the first kill_after_s after the first
    tick and the next ones KILL_SPACING_S apart. Returns the report folder, the heartbeats, commands and
    ticks heard (monotonic receive times) and {victim: (monotonic, wall-clock time, pid) of its kill}."""
    report = tmp_path / "report"
    # fresh seeded weights, no learning: the run does not depend on how good a shipped policy is
    launcher = subprocess.Popen([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--clock", "realtime",
                                 "--frames", str(frames), "--scenario", "static", "--report-dir", str(report),
                                 "--quiet", "--training", "false", "--policy", "none", "--mode", mode,
                                 "--on-lost", "continue"],
                                cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    bus = Bus(udpm_url)
    beats, cmds, ticks = {}, [], []
    bus.subscribe(ch.HEARTBEAT, lambda hb: beats.setdefault(hb.service, []).append((time.monotonic(), hb)))
    bus.subscribe(ch.ROBOT_CMD, lambda m: cmds.append((time.monotonic(), m)))
    bus.subscribe(ch.SIM_TICK, lambda m: ticks.append((time.monotonic(), m)))
    kills, pending = {}, list(victims)
    deadline = time.monotonic() + 120
    while launcher.poll() is None and time.monotonic() < deadline:
        bus.handle(0.01)
        due = ticks and time.monotonic() - ticks[0][0] > kill_after_s + KILL_SPACING_S * len(kills)
        if pending and due and pending[0] in beats:
            victim = pending.pop(0)
            pid = beats[victim][-1][1].pid
            os.kill(pid, signal.SIGKILL)
            kills[victim] = (time.monotonic(), time.time(), pid)
    out = launcher.communicate(timeout=30)[0]
    assert launcher.returncode == 0, out
    assert not pending, f"never saw {pending} beat (killed: {list(kills)})"
    return report, beats, cmds, ticks, kills


def test_every_killed_service_is_restarted_and_the_command_stays_fresh(udpm_url, tmp_path):
    frames = int((4.0 + KILL_SPACING_S * len(VICTIMS) + 2.0) * 25)  # 25 Hz; 6 s after the mux's kill
    report, beats, cmds, ticks, kills = run_and_kill(udpm_url, tmp_path, VICTIMS, frames)
    summary = json.loads((report / "summary.json").read_text())
    logged = [aquatrack.heartbeat_t.decode(ev.data) for ev in lcm.EventLog(str(report / "run.lcmlog"), "r")
              if ev.channel == ch.HEARTBEAT]
    for victim, (killed_at, _, old_pid) in kills.items():
        # restarted: a new process of that service beats, counting one restart
        after = [hb for t, hb in beats[victim] if t > killed_at]
        assert after and after[-1].pid != old_pid and after[-1].restarts == 1, victim
        assert summary["restarts"][victim] == 1, (victim, summary["restarts"])
        assert any(e["event"] == "exit" and e["service"] == victim for e in summary["events"]), victim
        assert any(hb.service == victim and hb.restarts == 1 for hb in logged), victim  # the log shows it
    # no NaN ever; the command in effect at the robot is never older than 200 ms
    assert all(math.isfinite(v) for _, m in cmds for v in (m.speed_m_s, m.yaw_rate_rad_s, m.pitch_rate_rad_s, m.heave_m_s))
    for _, tick in ticks[5:]:
        assert tick.command_age_s <= 0.2 + 0.041 or tick.command_timed_out, tick.command_age_s
    # until the mux is killed: ROBOT_CMD gaps as lcm-logger (native, one thread on the socket) received them:
    # this Python listener shares the 2 cores with the stack and can be descheduled for longer than a gap
    events = list(lcm.EventLog(str(report / "run.lcmlog"), "r"))
    start_us = min(ev.timestamp for ev in events if ev.channel == ch.SIM_TICK)
    mux_killed_us = kills["mux"][1] * 1e6
    logged_cmds = [(ev.timestamp * 1e-6, aquatrack.robot_cmd_t.decode(ev.data)) for ev in events
                   if ev.channel == ch.ROBOT_CMD and start_us + 0.2e6 < ev.timestamp < mux_killed_us]
    gap, at = max((b[0] - a[0], i) for i, (a, b) in enumerate(zip(logged_cmds, logged_cmds[1:])))
    around = [(round(t - logged_cmds[at][0], 3), m.frame_seq, m.source) for t, m in logged_cmds[at - 3:at + 4]]
    assert gap < 0.2, f"{gap:.3f} s without ROBOT_CMD; (s, frame, source) around it: {around}"


def test_killing_the_dqn_switches_to_pid_within_200_ms(udpm_url, tmp_path):
    _, beats, cmds, _, kills = run_and_kill(udpm_url, tmp_path, ["dqn"], 300, kill_after_s=1.5, mode="rl_only")
    killed_at = kills["dqn"][0]
    before = [m.source for t, m in cmds if killed_at - 0.5 < t < killed_at]
    assert before.count(S.SOURCE_DQN) > 0.8 * len(before)  # the DQN was driving
    restarted_at = min(t for t, hb in beats["dqn"] if t > killed_at)
    window = [(t, m.source) for t, m in cmds if killed_at < t < restarted_at]
    first_pid = min(t for t, src in window if src == S.SOURCE_PID)
    assert first_pid - killed_at < 0.2
    assert all(src != S.SOURCE_DQN for t, src in window if t > killed_at + 0.2)
