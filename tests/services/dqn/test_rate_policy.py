"""Rate policies (services/dqn/rate_policy.py): the observation and the action's meaning by hand; an exported
PPO policy, direct and residual, acting in the DQN service's slot on the bus (replayed, without torch) and in
the batched engine as in the in-process stack (the engine's parity: the same trials)."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from research.engine.levels import level_world
from research.engine.trials import batched_continuing_trials, inprocess_continuing_trials
from research.ppo import train as ppo
from services.dqn.rate_policy import OnnxRatePolicy, command_rates, exported_policy, observation
from services.runtime.modelfile import ModelFileError
from tests.conftest import ROOT
from tests.replay.harness import LOGS

RATE_MAX = np.array([0.5, 0.4])


@pytest.fixture(scope="module")
def policies(tmp_path_factory):
    """Two toy PPO policies (one block each), direct and residual."""
    out = {}
    for kind in ("direct", "residual"):
        folder = tmp_path_factory.mktemp(kind)
        assert ppo.main(["--out", str(folder), "--seed", "2", "--kind", kind, "--envs", "4", "--n-steps", "32",
                         "--batch-size", "64", "--n-epochs", "2", "--block-rollouts", "2", "--validation-frames", "20",
                         "--max-blocks", "1"]) == 0
        out[kind] = folder / "policy.onnx"
    return out


def test_observation_and_commands_by_hand():
    states = np.arange(6, dtype=np.float32).reshape(1, 6)
    pid = np.array([[0.25, -0.2]])
    assert observation(states, pid, "direct", RATE_MAX).tolist() == [[0, 1, 2, 3, 4, 5]]
    assert observation(states, pid, "residual", RATE_MAX).tolist() == [[0, 1, 2, 3, 4, 5, 0.5, -0.5]]
    # direct: a x rate_max, a clipped to [-1, 1]
    assert command_rates([[0.5, -3.0]], pid, "direct", 0.0, RATE_MAX).tolist() == [[0.25, -0.4]]
    # residual: pid + 0.25 a rate_max, within the limits: 0.25 + 0.25 * 1 * 0.5 = 0.375; -0.2 - 0.25 * 0.4 = -0.3
    assert command_rates([[2.0, -1.0]], pid, "residual", 0.25, RATE_MAX) == pytest.approx(np.array([[0.375, -0.3]]))
    assert command_rates([[1.0, 0.0]], [[0.45, 0.0]], "residual", 0.25, RATE_MAX).tolist() == [[0.5, 0.0]]


def test_the_export_says_its_kind_and_refuses_another_controller(policies):
    from services.dqn.core import ControllerConfig, policy_meta

    policy = exported_policy(policies["residual"], policy_meta(ControllerConfig(history=20)))
    assert isinstance(policy, OnnxRatePolicy) and (policy.kind, policy.bound) == ("residual", 0.25)
    with pytest.raises(ModelFileError, match="history is 20, expected 5"):
        exported_policy(policies["direct"], policy_meta(ControllerConfig(history=5)))


def test_the_dqn_service_acts_from_a_residual_policy_on_the_pids_proposal(policies):
    """Replayed on the recorded log, without torch: one DQN_RATE per TRACKS frame; where valid, within the bound of
    the same frame's PID_RATE, and the correction is not zero everywhere."""
    script = (
        "import json, sys\n"
        "from tests.replay.harness import replay, LOGS\n"
        f"out = replay('dqn', LOGS / 'sim_oracle.lcmlog', ['--training', 'false', '--onnx', {str(policies['residual'])!r}])\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'out': [m for n, m in out if n == 'DQN_RATE']}))\n")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["torch"] is False
    import lcm

    import aquatrack

    pid, frames = {}, 0
    for event in lcm.EventLog(str(LOGS / "sim_oracle.lcmlog"), "r"):
        if event.channel == "PID_RATE":
            m = aquatrack.rate_cmd_t.decode(event.data)
            pid[m.frame_seq] = (m.yaw_rate_rad_s, m.pitch_rate_rad_s, m.valid)
        frames += event.channel == "TRACKS"
    assert len(result["out"]) == frames
    valid = [m for m in result["out"] if m["valid"]]
    assert len(valid) > 100
    gaps = np.array([[m["yaw_rate_rad_s"] - pid[m["frame_seq"]][0], m["pitch_rate_rad_s"] - pid[m["frame_seq"]][1]]
                     for m in valid])
    assert np.abs(gaps).max() <= 0.25 * 0.5 + 1e-6 and np.abs(gaps).max() > 1e-3
    assert all(m["yaw_action"] == -1 and m["num_q_yaw"] == 0 for m in valid)


@pytest.mark.parametrize("kind", ["direct", "residual"])
def test_the_engine_runs_a_rate_policy_as_the_in_process_stack_does(policies, kind):
    """Continuing trials at C5+2 (2 seeds x 1,200 frames): the batched engine and the in-process stack of the
    service cores, the same exported policy: the same losses, the same rewards to float rounding."""
    seeds, world = [40_990, 40_991], level_world("C5+2")
    batched = batched_continuing_trials(policies[kind], 20, seeds, 1200, world=world)
    reference = inprocess_continuing_trials(policies[kind], 20, seeds, 1200, world=world)
    for b, r in zip(batched, reference):
        assert b["loss_events"] == r["loss_events"] and b["lost_runs"] == r["lost_runs"]
        assert b["visible_frames"] == r["visible_frames"]
        for axis in ("yaw", "pitch"):
            assert b[f"immediate_reward_{axis}"] == pytest.approx(r[f"immediate_reward_{axis}"], abs=1e-6)


def test_the_bus_stack_runs_a_residual_policy_in_the_learned_controllers_slot(policies, tmp_path):
    """deploy/start-sim.sh's launcher, lockstep, --policy residual.onnx --training false, 300 frames: the DQN
    service's proposals (the PID's rates corrected) drive, and waiting for PID_RATE costs no lockstep timeout."""
    from research.engine.parity import GREEDY_BUS
    from research.harness.bus import run_trial

    summary = run_trial(tmp_path / "bus", ["--frames", "300", "--policy", str(policies["residual"]), *GREEDY_BUS])
    assert summary["metrics"]["frames"] == 300 and summary["metrics"]["mux_share"].get("dqn", 0) >= 0.9
    assert summary["lockstep_timeouts"] == 0 and not summary["stopped_early"]
