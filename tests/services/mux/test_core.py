"""The shield/mux truth table, input by input, on the pure core."""
import math

import pytest

import aquatrack
from services.mux.core import MuxConfig, MuxCore
from services.runtime import channels as ch
from tests.helpers import tracks_msg

S = aquatrack.mux_status_t


def rate(channel_source, seq, yaw, pitch, valid=True):
    msg = aquatrack.rate_cmd_t()
    msg.utime, msg.frame_seq, msg.source, msg.valid = 1_000_000 + seq * 40_000, seq, channel_source, valid
    msg.yaw_rate_rad_s, msg.pitch_rate_rad_s = yaw, pitch
    return msg


def speed(seq, value=0.5, valid=True):
    msg = aquatrack.speed_cmd_t()
    msg.utime, msg.frame_seq, msg.valid, msg.speed_m_s = 1_000_000 + seq * 40_000, seq, valid, value
    return msg


def depth(seq, value):
    msg = aquatrack.depth_t()
    msg.utime, msg.valid, msg.depth_m = 1_000_000 + seq * 40_000, True, value
    return msg


def feed(core, seq, dqn=True, pid=True, spiral=True, spd=True, depth_m=5.0):
    if dqn:
        core.submit(ch.DQN_RATE, rate(0, seq, 0.11, 0.12))
    if pid:
        core.submit(ch.PID_RATE, rate(1, seq, 0.21, 0.22))
    if spiral:
        core.submit(ch.SPIRAL_RATE, rate(2, seq, 0.31, 0.0))
    if spd:
        core.submit(ch.PID_SPEED, speed(seq))
    if depth_m is not None:
        core.submit(ch.DEPTH, depth(seq, depth_m))


def unlimited(**kw):
    """Rate limits wide open, so one decision shows the chosen input unchanged."""
    return MuxConfig(rate_accel_max_rad_s2=1e6, speed_accel_max_m_s2=1e6, **kw)


def decide(core, seq=3, xc=0.0, yc=0.0, area=0.03, lost=False, **inputs):
    feed(core, seq, **inputs)
    return core.decide(tracks_msg(seq, xc=xc, yc=yc, area=area, lost=lost))


def test_lost_target_goes_to_spiral_with_search_speed():
    cmd, st = decide(MuxCore(unlimited()), lost=True)
    assert (cmd.source, cmd.yaw_rate_rad_s, cmd.speed_m_s) == (S.SOURCE_SPIRAL, pytest.approx(0.31), pytest.approx(0.1))
    cmd, st = decide(MuxCore(unlimited()), lost=True, spiral=False)
    assert cmd.source == S.SOURCE_STOP and cmd.speed_m_s == 0 and st.safety_flags & S.SAFETY_STALE_CONTROLLER


def test_inside_region_dqn_drives_with_pid_speed():
    cmd, st = decide(MuxCore(unlimited()), xc=0.1, yc=-0.1)
    assert cmd.source == S.SOURCE_DQN and st.source == S.SOURCE_DQN
    assert (cmd.yaw_rate_rad_s, cmd.pitch_rate_rad_s, cmd.speed_m_s) == pytest.approx((0.11, 0.12, 0.5))
    assert st.dqn_fresh and st.pid_fresh and st.outer_margin == pytest.approx(0.2)


@pytest.mark.parametrize("xc,yc", [(0.65, 0.0), (0.0, -0.61), (-0.9, 0.9)])
def test_outer_region_pid_or_random_at_the_configured_rate(xc, yc):
    core = MuxCore(unlimited(seed=5))
    sources = [decide(core, seq=k, xc=xc, yc=yc)[0].source for k in range(2000)]
    share_random = sources.count(S.SOURCE_RANDOM) / len(sources)
    assert set(sources) == {S.SOURCE_PID, S.SOURCE_RANDOM}
    assert share_random == pytest.approx(0.3, abs=0.04)


def test_margin_boundary_and_schedule():
    # margin 0.2 of the image: the outer region starts at |x_c| > 1 - 2 * 0.2 = 0.6
    core = MuxCore(unlimited(random_action_prob=0.0))
    assert decide(core, seq=1, xc=0.59)[0].source == S.SOURCE_DQN
    assert decide(core, seq=2, xc=0.61)[0].source == S.SOURCE_PID
    sched = MuxCore(unlimited(outer_margin_decay_frames=100, random_action_prob=0.0))
    margins = [decide(sched, seq=k, xc=0.85)[1].outer_margin for k in range(101)]
    assert margins[0] == pytest.approx(0.2) and margins[50] == pytest.approx(0.1) and margins[100] == 0.0
    assert decide(sched, seq=200, xc=0.99)[0].source == S.SOURCE_DQN  # no outer region left


def test_pid_only_and_rl_only_modes():
    assert decide(MuxCore(unlimited(mode="pid_only")), xc=0.0)[0].source == S.SOURCE_PID
    assert decide(MuxCore(unlimited(mode="rl_only")), xc=0.95)[0].source == S.SOURCE_DQN
    with pytest.raises(ValueError, match="valid: pid_only, shared, rl_only"):
        MuxCore(MuxConfig(mode="dqn"))


def test_stale_inputs_fall_back_dqn_pid_stop():
    cmd, st = decide(MuxCore(unlimited()), dqn=False)
    assert cmd.source == S.SOURCE_PID and not st.dqn_fresh and "DQN_RATE not fresh" in st.reason
    cmd, st = decide(MuxCore(unlimited()), dqn=False, pid=False)
    assert cmd.source == S.SOURCE_STOP and st.safety_flags & S.SAFETY_STALE_CONTROLLER
    core = MuxCore(unlimited())
    core.submit(ch.DQN_RATE, rate(0, 2, 0.4, 0.4))  # made for the previous frame: stale now
    feed(core, 3, dqn=False)
    assert core.decide(tracks_msg(3))[0].source == S.SOURCE_PID
    core.submit(ch.DQN_RATE, rate(0, 4, 0.4, 0.4, valid=False))  # invalid output
    feed(core, 4, dqn=False)
    assert core.decide(tracks_msg(4))[0].source == S.SOURCE_PID


def test_missing_speed_stops_forward_motion_but_keeps_steering():
    cmd, _ = decide(MuxCore(unlimited()), spd=False)
    assert cmd.source == S.SOURCE_DQN and cmd.speed_m_s == 0.0


def test_safety_too_close_and_too_deep():
    cmd, st = decide(MuxCore(unlimited()), area=0.5)
    assert cmd.speed_m_s == 0.0 and st.safety_flags & S.SAFETY_TOO_CLOSE
    cmd, st = decide(MuxCore(unlimited()), depth_m=30.0)
    assert (cmd.speed_m_s, cmd.pitch_rate_rad_s, cmd.heave_m_s) == (0.0, 0.0, pytest.approx(0.3))
    assert st.safety_flags & S.SAFETY_TOO_DEEP


def test_saturation_and_rate_limit():
    core = MuxCore(MuxConfig(rate_accel_max_rad_s2=2.0, yaw_rate_max_rad_s=0.3))
    core.submit(ch.DQN_RATE, rate(0, 1, 5.0, -5.0))
    feed(core, 1, dqn=False)
    cmd, _ = core.decide(tracks_msg(1))
    assert cmd.yaw_rate_rad_s == pytest.approx(2.0 * 0.04)  # 40 ms at 2 rad/s^2
    for k in range(2, 20):
        core.submit(ch.DQN_RATE, rate(0, k, 5.0, -5.0))
        feed(core, k, dqn=False)
        cmd, _ = core.decide(tracks_msg(k))
    assert cmd.yaw_rate_rad_s == pytest.approx(0.3) and cmd.pitch_rate_rad_s == pytest.approx(-0.5)


def test_stale_tracks_stop_and_ready_skips_dead_inputs():
    core = MuxCore(unlimited())
    decide(core, seq=1)
    cmd, st = core.decide_without_tracks(2_000_000)
    assert cmd.source == S.SOURCE_STOP and cmd.frame_seq == -1 and st.safety_flags & S.SAFETY_STALE_TRACKS
    assert all(math.isfinite(v) for v in (cmd.speed_m_s, cmd.yaw_rate_rad_s))
    for k in range(2, 6):  # the DQN died: after 3 misses the mux stops waiting for it
        decide(core, seq=k, dqn=False)
    feed(core, 6, dqn=False)
    assert core.ready(tracks_msg(6))


def test_a_forged_jump_in_utime_does_not_let_the_rates_swing_at_once():
    """The rate limiter steps by the frame period: inputs and TRACKS 100 s in the future move yaw by at
    most accel x 1/25 s, not its whole range."""
    from services.mux.core import FRAME_PERIOD_S

    core = MuxCore(MuxConfig(mode="pid_only"))
    feed(core, 0)
    before, _ = core.decide(tracks_msg(0))
    jump = 100_000_000  # forged: 100 s later
    pid, spd, dep = rate(1, 1, 0.5, 0.0), speed(1), depth(1, 5.0)
    for msg in (pid, spd, dep):
        msg.utime += jump
    core.submit(ch.PID_RATE, pid)
    core.submit(ch.PID_SPEED, spd)
    core.submit(ch.DEPTH, dep)
    tracks = tracks_msg(1, xc=0.5)
    tracks.utime += jump
    after, _ = core.decide(tracks)
    step = MuxConfig().rate_accel_max_rad_s2 * FRAME_PERIOD_S
    assert before.yaw_rate_rad_s == pytest.approx(0.21)
    assert after.yaw_rate_rad_s == pytest.approx(before.yaw_rate_rad_s + step)  # limited, not 0.5
    assert FRAME_PERIOD_S == pytest.approx(0.04)


# -- the shared pure functions, on floats and on arrays ------------------------------------------------------
POLICY_CASES = [
    # mode, lost, outer, explore, pid fresh, dqn fresh, spiral fresh -> source (by hand from the module docstring)
    ("shared", True, False, False, True, True, True, S.SOURCE_SPIRAL),
    ("shared", True, False, False, True, True, False, S.SOURCE_STOP),
    ("shared", False, False, False, True, True, False, S.SOURCE_DQN),
    ("shared", False, False, False, True, False, False, S.SOURCE_PID),
    ("shared", False, True, False, True, True, False, S.SOURCE_PID),
    ("shared", False, True, False, False, True, False, S.SOURCE_DQN),
    ("shared", False, True, False, False, False, True, S.SOURCE_STOP),
    ("shared", False, True, True, False, False, False, S.SOURCE_RANDOM),
    ("pid_only", False, False, False, False, True, True, S.SOURCE_STOP),
    ("pid_only", False, False, False, True, True, True, S.SOURCE_PID),
    ("rl_only", False, False, False, True, False, True, S.SOURCE_PID),
    ("rl_only", False, False, False, True, True, True, S.SOURCE_DQN),
    ("rl_only", True, False, False, True, True, False, S.SOURCE_STOP),
]


@pytest.mark.parametrize("mode", ["shared", "pid_only", "rl_only"])
def test_policy_source_by_hand_on_floats_and_on_an_array(mode):
    import numpy as np

    from services.mux.core import policy_source
    cases = [c for c in POLICY_CASES if c[0] == mode]
    for _, *inputs, expected in cases:
        assert policy_source(mode, *inputs) == expected
    columns = [np.array(col) for col in zip(*(c[1:-1] for c in cases))]
    assert policy_source(mode, *columns).tolist() == [c[-1] for c in cases]


def test_speed_and_safety_by_hand_on_floats_and_on_an_array():
    import numpy as np

    from services.mux.core import command_speed, safety
    c = MuxConfig()
    # lost and searching: the search speed; a controller driving with a fresh PID speed: the PID's; stop: 0
    rows = [(True, S.SOURCE_SPIRAL, True, 0.7, c.search_speed_m_s), (False, S.SOURCE_DQN, True, 0.7, 0.7),
            (False, S.SOURCE_RANDOM, False, 0.7, 0.0), (False, S.SOURCE_STOP, True, 0.7, 0.0)]
    for lost, source, fresh, pid_speed, expected in rows:
        assert command_speed(c, lost, source, fresh, pid_speed) == expected
    arrays = [np.array(col) for col in zip(*(r[:-1] for r in rows))]
    assert command_speed(c, *arrays).tolist() == [r[-1] for r in rows]
    # too close (area 0.31 > 0.3, seen): speed 0; too deep (fresh 26 m > 25 m): speed 0, pitch 0, rise
    cases = [(False, 0.31, False, 0.0, 0.5, 0.2, (0.0, 0.2, 0.0, S.SAFETY_TOO_CLOSE)),
             (True, 0.31, False, 0.0, 0.5, 0.2, (0.5, 0.2, 0.0, 0)),
             (False, 0.1, True, 26.0, 0.5, 0.2, (0.0, 0.0, c.rise_heave_m_s, S.SAFETY_TOO_DEEP)),
             (False, 0.1, False, 26.0, 0.5, 0.2, (0.5, 0.2, 0.0, 0)),
             (False, 0.4, True, 30.0, 0.5, 0.2, (0.0, 0.0, c.rise_heave_m_s, S.SAFETY_TOO_CLOSE | S.SAFETY_TOO_DEEP))]
    for *inputs, expected in cases:
        assert safety(c, *inputs) == expected
    out = safety(c, *[np.array(col) for col in zip(*(k[:-1] for k in cases))])
    assert [tuple(v) for v in zip(*(o.tolist() for o in out))] == [k[-1] for k in cases]
