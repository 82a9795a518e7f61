"""PID against hand-worked values; the in-process stack tracks with it."""
import pytest

from services.pid.core import Pid, PidConfig, PidCore, PidGains
from tests.helpers import tracks_msg


def test_pid_proportional_integral_derivative_by_hand():
    pid = Pid(PidGains(kp=2.0, ki=0.5, kd=0.0, out_min=-10, out_max=10, derivative_tau_s=0.1))
    assert pid.update(1.0, 0.0) == pytest.approx(2.0)            # P only at the first sample
    assert pid.update(1.0, 0.1) == pytest.approx(2.0 + 0.5 * 0.1)  # integral 0.1
    assert pid.update(-1.0, 0.3) == pytest.approx(-2.0 + 0.5 * (0.1 - 0.2))


def test_pid_derivative_acts_on_low_passed_error():
    pid = Pid(PidGains(kp=0.0, ki=0.0, kd=1.0, out_min=-100, out_max=100, derivative_tau_s=0.1))
    pid.update(0.0, 0.0)
    # alpha = dt / (tau + dt) = 0.1 / 0.2: filtered error 0.5, derivative 0.5 / 0.1 = 5
    assert pid.update(1.0, 0.1) == pytest.approx(5.0)
    # next: filtered 0.5 + 0.5 * 0.5 = 0.75, derivative 2.5
    assert pid.update(1.0, 0.2) == pytest.approx(2.5)


def test_pid_saturation_and_anti_windup():
    pid = Pid(PidGains(kp=1.0, ki=1.0, kd=0.0, out_min=-1, out_max=1, derivative_tau_s=0.1))
    pid.update(5.0, 0.0)
    for k in range(1, 50):
        assert pid.update(5.0, k * 0.1) == 1.0
    assert pid.integral == 0.0  # saturated in the error's direction: no wind-up
    # the error reverses: the output leaves saturation at once
    assert pid.update(-0.5, 5.0) == pytest.approx(-0.5 + 1.0 * (-0.5 * 0.1))


def test_pid_core_signs_and_lost_target():
    core = PidCore(PidConfig())
    speed, rate = core.step(tracks_msg(0, xc=0.4, yc=-0.2, area=0.01))
    assert rate.valid and rate.yaw_rate_rad_s > 0 and rate.pitch_rate_rad_s < 0  # right -> turn right; above -> nose up
    assert speed.speed_m_s > PidConfig().speed_base_m_s  # small target: speed up
    speed, rate = core.step(tracks_msg(1, lost=True))
    assert not rate.valid and not speed.valid and core.yaw.integral == 0.0


def test_random_setpoints_move_on_their_period_and_repeat_under_seed():
    cfg = PidConfig(random_setpoints=True, random_setpoint_period_s=2.0, seed=3)
    a, b = PidCore(cfg), PidCore(cfg)
    seen = []
    for k in range(150):
        a.step(tracks_msg(k))
        b.step(tracks_msg(k))
        seen.append(a.setpoint)
        assert a.setpoint == b.setpoint
        assert max(abs(v) for v in a.setpoint) <= cfg.random_setpoint_max
    assert len(set(seen)) == 3  # 6 s / 2 s period


def test_inprocess_stack_tracks_with_pid_and_repeats():
    from research.harness.inprocess import InProcessStack, StackConfig
    from services.mux.core import MuxConfig
    from sim.core import SimConfig, WorldParams

    def run():
        stack = InProcessStack(StackConfig(world=WorldParams(sim=SimConfig(scenario="circle", seed=2)),
                                           mux=MuxConfig(mode="pid_only")))
        summary = stack.run(400)
        stack.close()
        return summary

    a, b = run(), run()
    assert a == b
    assert a["frames"] == 400 and a["visible_frames"] >= 380 and a["mux_share"] == {"pid": 1.0}
    assert a["immediate_reward_yaw"] > 0.3 and a["immediate_reward_pitch"] > 0.3
