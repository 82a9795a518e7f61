"""BatchedWorld against N separate SimCore runs (the PyBullet stack's simulator): per frame, the swimmer's
state, its commands (the one the gait follows and the one acting after the delay and lag), the diver,
the oracle's noise-free geometry and its detections through the error model agree to 1e-6 (absolute, SI
units and pixels) over 2,000 frames, coupled model, random scenario with water, one world with a failed
flipper; commands from a seeded random walk with rejected (NaN) and out-of-range ones and a gap that trips
the command timeout."""
import dataclasses

import numpy as np
import pytest

import aquatrack
from research.engine.twin import BatchedWorld, with_faults
from sim.core import SimConfig, SimCore, WorldParams
from sim.params import SwimmerParams

TOL = 1e-6
FAULTS = ((False,) * 6, (False,) * 6, (False, True, False, False, False, False))


def commands(frames: int, n: int, seed: int) -> np.ndarray:
    """(frames, n, 5) commands: a smooth random walk, some beyond the saturation, a few NaN rows (no
    command) and a 12-frame gap in world 0 (its command times out)."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0.0, 0.05, (frames, n, 5)), axis=0)
    cmd = np.tanh(walk) * np.array([1.4, 0.3, 0.5, 1.2, 0.6])  # speed, roll, pitch, yaw rates, heave
    cmd[rng.random((frames, n)) < 0.02] = np.nan
    cmd[300:312, 0] = np.nan
    return cmd


def robot_cmd(row) -> aquatrack.robot_cmd_t:
    c = aquatrack.robot_cmd_t()
    c.speed_m_s, c.roll_rate_rad_s, c.pitch_rate_rad_s, c.yaw_rate_rad_s, c.heave_m_s = (float(v) for v in row)
    return c


def flat(core: SimCore) -> np.ndarray:
    """One world's frame as the vector compared: state, commands, diver, view."""
    s = core.swimmer.state()
    d = core.diver.pose
    v = core.camera.target_view(s, d)
    box = v.box if v.box is not None else (0.0, 0.0, 0.0, 0.0)
    return np.concatenate([s.position_m, s.orientation_xyzw, s.linear_velocity_m_s, s.angular_velocity_body_rad_s,
                           core.swimmer.cs.command[0], core.swimmer.cs.lag[0], d.position_m, [d.yaw_rad], d.velocity_m_s,
                           box, [v.box is not None, v.distance_m, v.visibility, v.in_fog, core.swimmer.t_s,
                                 core.command_timed_out]])


def flat_twin(w) -> np.ndarray:
    v = w.view
    box = np.where(v.has_box[:, None], v.box, 0.0)
    return np.concatenate([w.position_m, w.orientation_xyzw, w.linear_velocity_m_s, w.angular_velocity_body_rad_s,
                           w.command, w.acting_command, w.diver_position_m, w.diver_yaw_rad[:, None], w.diver_velocity_m_s,
                           box, np.stack([v.has_box, v.distance_m, v.visibility, v.in_fog, w.t_s], axis=1)], axis=1)


def run_both(seeds, worlds, twin_worlds, frames: int):
    cores = [SimCore(w) for w in worlds]
    twin = BatchedWorld(len(seeds), seeds, twin_worlds)
    cmds = commands(frames, len(seeds), 99)
    worst = np.zeros(flat(cores[0]).shape[0])
    timed_out = saturated = detected = 0
    worst_det = 0.0
    for k in range(frames):
        obs = twin.observe()
        dets = twin.detect(obs.view)
        for i, core in enumerate(cores):  # as SimCore.outputs() calls its oracle
            want_dets = core.oracle.detect(core.camera.target_view(core.swimmer.state(), core.diver.pose))
            if len(want_dets) != len(dets[i]):
                worst_det = np.inf
            elif want_dets:
                worst_det = max(worst_det, float(np.abs(np.array(want_dets) - np.array(dets[i])).max()))
            detected += len(want_dets)
        got = flat_twin(obs)
        got = np.concatenate([got, twin.command_timed_out[:, None]], axis=1)
        want = np.array([flat(c) for c in cores])
        worst = np.maximum(worst, np.abs(got - want).max(axis=0))
        timed_out += int(twin.command_timed_out.sum())
        saturated += int((twin.cs.shares < 1.0).any(axis=1).sum())
        for i, core in enumerate(cores):
            core.apply_command(robot_cmd(cmds[k, i]))
            core.advance()
        twin.step(cmds[k])
    stats = dict(rejected=[c.swimmer.rejected_commands for c in cores], twin_rejected=twin.rejected_commands.tolist(),
                 clamped=[c.swimmer.clamped_commands for c in cores], twin_clamped=twin.clamped_commands.tolist(),
                 timed_out_frames=timed_out, saturated_frames=saturated, worst_detection=worst_det,
                 detections=detected)
    for c in cores:
        c.close()
    return worst, stats, twin


def worlds_for(seeds, faults):
    return [with_faults(WorldParams(sim=SimConfig(seed=s, scenario="random")), f) for s, f in zip(seeds, faults)]


def test_twin_equals_separate_simcore_runs_over_2000_frames_with_water_and_a_failed_flipper():
    seeds = [0, 1, 2]
    worlds = worlds_for(seeds, FAULTS)
    worst, stats, twin = run_both(seeds, worlds, worlds, 2000)
    print("max abs difference per field:", np.array2string(worst, precision=2), "detections:", stats["worst_detection"],
          "of", stats["detections"])
    assert worst.max() <= TOL
    assert stats["worst_detection"] <= TOL and stats["detections"] > 500  # the oracle's error model, same draws
    assert stats["rejected"] == stats["twin_rejected"] and stats["clamped"] == stats["twin_clamped"]
    assert min(stats["clamped"]) > 0 and min(stats["rejected"]) > 0
    assert twin.water_on.all() and np.abs(twin.ws.current_mean).max() > 0.01  # the water did act
    assert stats["timed_out_frames"] > 0 and stats["saturated_frames"] > 0  # the timeout and the flippers' limits acted


def test_twin_comparison_fails_when_the_twin_differs():
    """The check can fail: the twin with the failed flipper in another world differs by far more than TOL."""
    seeds = [0, 1, 2]
    worlds = worlds_for(seeds, FAULTS)
    wrong = worlds_for(seeds, (FAULTS[2], FAULTS[0], FAULTS[0]))
    worst, stats, _twin = run_both(seeds, worlds, wrong, 150)
    assert worst.max() > 1e-3 and stats["worst_detection"] > 1e-3


def test_twin_reset_of_some_rows_equals_a_fresh_world():
    seeds = [4, 5, 6]
    worlds = worlds_for(seeds, FAULTS)
    twin = BatchedWorld(3, seeds, worlds)
    cmds = commands(50, 3, 1)
    for k in range(50):
        twin.step(cmds[k])
    twin.reset([9], rows=[1])
    fresh = BatchedWorld(1, [9], [worlds[1]])
    for k in range(50):
        twin.step(cmds[k])
        fresh.step(cmds[k][1:2])
    a, b = flat_twin(twin.observe())[1], flat_twin(fresh.observe())[0]
    np.testing.assert_allclose(a, b, atol=0, rtol=0)
    with pytest.raises(ValueError, match="coupled"):
        BatchedWorld(1, [0], [WorldParams(swimmer=SwimmerParams(hydro="simple"))])


def padded(dets) -> np.ndarray:
    """Per-env detection lists as (N, D, 5), NaN rows past each env's detections."""
    out = np.full((len(dets), max(1, max(len(d) for d in dets)), 5), np.nan)
    for i, d in enumerate(dets):
        if d:
            out[i, :len(d)] = d
    return out


def test_closed_loop_twin_and_batched_control_equal_the_in_process_pybullet_stacks():
    """The whole loop, shared mode with a greedy DQN: BatchedWorld + research.engine.control.BatchControl
    against N InProcessStacks (SimCore on PyBullet and the scalar cores): per frame the swimmer's state and
    the commands agree to 1e-6 over 2,000 frames, with water and a failed flipper; an env lost beyond
    recovery restarts its scenario with the lost-target rule's seed on both sides."""
    import torch

    from research.engine.control import BatchControl, ControlConfig
    from research.gains import pre_search_pid
    from research.harness.inprocess import InProcessStack, StackConfig
    from services.dqn.agent import DoubleDqnAgent
    from services.dqn.core import ControllerConfig, DqnCore
    from services.launcher.lost_target import lost_beyond_recovery_now, reset_seed
    from services.launcher.metrics import TrialMetrics
    from services.mux.core import MuxConfig

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        seeds, frames = [0, 1, 2], 2000
        worlds = worlds_for(seeds, FAULTS)
        # a short lost limit, so that envs are lost beyond recovery and restart within the 2,000 frames
        # and the pre-search PID gains, which lose the target more often than the shipped ones
        cfg = StackConfig(controller=ControllerConfig(training=False), mux=MuxConfig(mode="shared"), pid=pre_search_pid(),
                          lost_limit_frames=20)
        torch.manual_seed(0)
        agent = DoubleDqnAgent(cfg.controller.history * 6, (cfg.controller.n_yaw_levels, cfg.controller.n_pitch_levels),
                               cfg.dqn)
        stacks = []
        for s, w in zip(seeds, worlds):
            pid, mux = dataclasses.replace(cfg.pid, seed=s), dataclasses.replace(cfg.mux, seed=s)
            c = dataclasses.replace(cfg, world=w, pid=pid, mux=mux)
            stacks.append(InProcessStack(c, dqn_core=DqnCore(c.controller, c.dqn, c.reward, agent)))
        twin = BatchedWorld(len(seeds), seeds, worlds)
        control = BatchControl(ControlConfig.from_stack(cfg), seeds, agent)
        resets = [0] * len(seeds)
        worst, restarts, sources = 0.0, 0, set()
        for _k in range(frames):
            obs = twin.observe()
            out = control.step(padded(twin.detect(obs.view)), twin.utime, -obs.position_m[:, 2])
            mine = np.column_stack([flat_twin(obs)[:, :13], out.speed, out.yaw, out.pitch, out.heave, out.source,
                                    out.lost_now])
            rows = []
            for i, stack in enumerate(stacks):
                state = stack.sim.swimmer.state()
                tracks = stack.perceive()
                rate, _stats = stack.dqn.step(tracks)
                cmd, status = stack.actuate(tracks, rate)
                now = lost_beyond_recovery_now(stack.metrics)
                if now:  # as research.dqn.vector_train ends an episode: metrics restart, the scenario too
                    stack.metrics = TrialMetrics(lost_limit_frames=stack.metrics.lost_limit_frames)
                    stack.sim.reset(reset_seed(seeds[i], resets[i]))
                    resets[i] += 1
                rows.append([*state.position_m, *state.orientation_xyzw, *state.linear_velocity_m_s,
                             *state.angular_velocity_body_rad_s, cmd.speed_m_s, cmd.yaw_rate_rad_s, cmd.pitch_rate_rad_s,
                             cmd.heave_m_s, status.source, now])
                sources.add(status.source)
            worst = max(worst, float(np.abs(mine - np.array(rows, float)).max()))
            commands = np.column_stack([out.speed, np.zeros(len(seeds)), out.pitch, out.yaw, out.heave])
            twin.step(commands)
            if out.lost_now.any():
                lost = np.flatnonzero(out.lost_now)
                twin.reset(out.reset_seeds[lost], rows=lost)
                restarts += len(lost)
        print(f"closed loop: max abs difference {worst:.3g}, restarts {restarts}, mux sources {sorted(sources)}")
        assert worst <= TOL
        assert len(sources) >= 3 and restarts > 0  # several controllers drove; the lost-target rule restarted envs
    finally:
        torch.set_num_threads(threads)
        for stack in stacks:
            stack.close()
