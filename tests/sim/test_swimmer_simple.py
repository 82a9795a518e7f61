"""Simulator physics of the simple model against closed forms: drag, buoyancy, delay, faults, damping
(the coupled model: tests/sim/test_swimmer_coupled.py)."""
import math

import numpy as np
import pytest

from services.runtime.config import replace
from sim.params import SwimmerParams
from sim.swimmer import SwimmerSim


@pytest.fixture
def params():
    return SwimmerParams(hydro="simple")


def run_for(sim: SwimmerSim, seconds: float):
    for _ in range(int(round(seconds * sim.control_rate_hz))):
        state = sim.step_control()
    return state


@pytest.mark.parametrize("force_n", [5.0, 20.0])
def test_forward_terminal_speed_matches_drag_closed_form(params, force_n):
    sim = SwimmerSim(params)
    sim.extra_force_body_n = (force_n, 0.0, 0.0)
    state = run_for(sim, 25.0)
    expected = math.sqrt(2 * force_n / (params.rho_kg_m3 * params.cd_x * params.area_x_m2))  # F = 1/2 rho v^2 Cd A
    speed = float(np.linalg.norm(state.linear_velocity_m_s))
    assert speed == pytest.approx(expected, rel=0.02)
    assert abs(state.linear_velocity_m_s[2]) < 1e-3 * expected  # neutral: no vertical drift


@pytest.mark.parametrize("b_coef", [0.9, 1.08])
def test_vertical_terminal_speed_matches_buoyancy_closed_form(params, b_coef):
    p = replace(params, buoyancy_coef=b_coef)
    sim = SwimmerSim(p)
    state = run_for(sim, 25.0)
    m, g = p.mass_kg, p.gravity_m_s2
    expected = math.sqrt(2 * m * g * abs(1 - b_coef) / (p.rho_kg_m3 * p.cd_z * p.area_z_m2))
    vz = state.linear_velocity_m_s[2]
    assert abs(vz) == pytest.approx(expected, rel=0.02)
    assert math.copysign(1, vz) == math.copysign(1, b_coef - 1)  # sinks below 1, rises above


@pytest.mark.parametrize("delay_s", [0.35, 0.5])
def test_step_response_onset_equals_configured_delay(params, delay_s):
    sim = SwimmerSim(replace(params, transport_delay_s=delay_s))
    run_for(sim, 1.0)
    t_command = sim.t_s
    sim.set_command(yaw_rate_rad_s=0.4)
    onset = None
    while sim.t_s < t_command + 2.0:
        sim.step_physics()
        if abs(sim.state().angular_velocity_body_rad_s[2]) > 1e-9:
            # the step that first moved the body began one dt before the sample
            onset = sim.t_s - sim.dt_s - t_command
            break
    assert onset is not None
    assert abs(onset - delay_s) <= sim.dt_s + 1e-9


def heading_after_straight_swim(params, faulty):
    sim = SwimmerSim(replace(params, flipper_faulty=faulty))
    sim.set_command(speed_m_s=0.8)
    state = run_for(sim, 8.0)
    return state.rpy_rad[2], float(np.linalg.norm(state.linear_velocity_m_s))


def test_faulty_right_rear_flipper_makes_straight_command_turn_right(params):
    healthy_yaw, healthy_speed = heading_after_straight_swim(params, (False,) * 6)
    faulty_yaw, _ = heading_after_straight_swim(params, (False,) * 5 + (True,))
    assert abs(healthy_yaw) < 1e-9 and healthy_speed == pytest.approx(0.8, rel=0.02)
    # left thrust outweighs the right: moment -y T_x < 0 about z, the robot turns right (yaw falls)
    assert faulty_yaw < -math.radians(10)


def test_nominal_yaw_rate_equals_command_and_damping_lowers_it(params):
    rates = []
    for scale in (1.0, 2.0):
        sim = SwimmerSim(replace(params, angular_damping_scale=scale))
        sim.set_command(yaw_rate_rad_s=0.3)
        state = run_for(sim, 6.0)
        rates.append(-state.angular_velocity_body_rad_s[2])  # positive yaw command turns right: -omega_z
    # linear angular drag: omega = M / (D s), and the gait sets M = D * command
    assert rates[0] == pytest.approx(0.3, rel=0.01)
    assert rates[1] == pytest.approx(0.15, rel=0.01)


def test_control_rate_must_divide_physics_rate():
    with pytest.raises(ValueError, match="must divide"):
        SwimmerSim(physics_rate_hz=100.0, control_rate_hz=30.0)


def test_non_finite_command_rejected_and_out_of_range_clamped(params):
    sim = SwimmerSim(params)
    assert sim.set_command(speed_m_s=0.5)
    assert not sim.set_command(speed_m_s=math.nan)
    assert not sim.set_command(yaw_rate_rad_s=math.inf)
    assert sim.command[0] == 0.5 and sim.rejected_commands == 2
    assert sim.set_command(yaw_rate_rad_s=50.0)
    assert sim.command[3] == params.rate_max_rad_s and sim.clamped_commands == 1


def test_gait_allocation_reproduces_desired_wrench(params):
    from sim.swimmer import GaitModel

    gait = GaitModel(params)
    cmd = (0.5, 0.1, -0.2, 0.3, 0.05)
    wrench = gait.body_wrench(gait.flipper_thrusts(cmd, (False,) * 6))
    speed, roll, pitch, yaw, heave = cmd
    d = params.angular_damping_nms
    expected = [0.5 * 1000 * params.cd_x * params.area_x_m2 * speed ** 2,
                0.5 * 1000 * params.cd_z * params.area_z_m2 * heave ** 2, d[0] * roll, d[1] * pitch, -d[2] * yaw]
    assert wrench == pytest.approx(expected, abs=1e-9)
