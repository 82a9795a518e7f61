"""The exported ONNX policy: the same Q values as torch on recorded states, a DQN service acting from it
without importing torch, and bad files refused with one line."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from research.dqn.pretrain import replay_logs
from services.dqn.agent import DoubleDqnAgent, DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS, shipped_policy
from services.dqn.core import ControllerConfig, DqnCore, policy_meta
from services.dqn.reward import RewardConfig
from services.runtime.modelfile import ModelFileError
from tests.conftest import ROOT
from tests.helpers import assert_float32_close
from tests.replay.harness import LOGS

pytest.importorskip("onnxruntime")
from services.dqn.export import export  # noqa: E402  (needs onnx, present when onnxruntime is)
from services.dqn.onnx_policy import OnnxPolicy  # noqa: E402

POLICY = shipped_policy(20)


@pytest.fixture(scope="module")
def onnx_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "dqn_h20.onnx"
    export(POLICY, out)
    return out


def recorded_states(n: int) -> np.ndarray:
    """History states the controller built from the recorded replay log (TRACKS, PID_SPEED, ROBOT_CMD)."""
    controller = ControllerConfig(history=20, training=True)
    core = DqnCore(controller, DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_starts": 10**9, "replay_size": 10_000}),
                   RewardConfig())
    replay_logs(core, [LOGS / "sim_oracle.lcmlog"])
    assert core.agent.memory.size >= n
    return core.agent.memory.states[:n]


def test_onnx_q_values_equal_torch_on_100_recorded_states(onnx_file):
    states = recorded_states(100)
    agent = DoubleDqnAgent(120, (9, 9), DqnConfig())
    agent.load(POLICY, load_optimizer=False)
    policy = OnnxPolicy(onnx_file, policy_meta(ControllerConfig(history=20)))
    for q_torch, q_onnx in zip(agent.q_values(states), policy.q_values(states)):
        assert q_onnx.shape == (100, 9)
        assert_float32_close(q_onnx, q_torch)
        assert np.array_equal(q_torch.argmax(axis=1), q_onnx.argmax(axis=1))
    assert policy.steps == agent.steps


def test_a_dueling_policy_exports_with_its_value_layer(tmp_path):
    torch_seeded = DoubleDqnAgent(120, (9, 9), DqnConfig(dueling=True, seed=5))
    torch_seeded.save(tmp_path / "dueling.pt", meta=policy_meta(ControllerConfig(history=20)))
    export(tmp_path / "dueling.pt", tmp_path / "dueling.onnx")
    policy = OnnxPolicy(tmp_path / "dueling.onnx", policy_meta(ControllerConfig(history=20)))
    states = recorded_states(50)
    for q_torch, q_onnx in zip(torch_seeded.q_values(states), policy.q_values(states)):
        assert_float32_close(q_onnx, q_torch)


def test_dqn_service_acts_from_onnx_without_torch_as_the_checkpoint_does(onnx_file):
    script = (
        "import json, sys\n"
        "from tests.replay.harness import replay, LOGS\n"
        f"out = replay('dqn', LOGS / 'sim_oracle.lcmlog', ['--training', 'false', '--seed', '0', '--onnx', {str(onnx_file)!r},"
        " '--history', '20'])\n"
        "print(json.dumps({'torch': 'torch' in sys.modules, 'out': [m for n, m in out if n == 'DQN_RATE']}))\n")
    run = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert result["torch"] is False
    from tests.replay.harness import replay

    reference = [m for n, m in replay("dqn", LOGS / "sim_oracle.lcmlog", ["--training", "false", "--seed", "0",
                                                                          "--checkpoint", str(POLICY), "--history", "20"])
                 if n == "DQN_RATE"]
    assert len(result["out"]) == len(reference) > 100
    for a, b in zip(result["out"], reference):
        assert (a["yaw_action"], a["pitch_action"], a["valid"]) == (b["yaw_action"], b["pitch_action"], b["valid"])
        assert_float32_close(a["q_yaw"], b["q_yaw"])
        assert_float32_close(a["q_pitch"], b["q_pitch"])


def test_bad_onnx_files_are_one_line_errors(onnx_file, tmp_path):
    flipped = tmp_path / "flipped.onnx"
    data = bytearray(onnx_file.read_bytes())
    data[len(data) // 2] ^= 0x40
    flipped.write_bytes(bytes(data))
    (tmp_path / "flipped.onnx.sha256").write_text((onnx_file.parent / (onnx_file.name + ".sha256")).read_text())
    with pytest.raises(ModelFileError, match="checksum mismatch"):
        OnnxPolicy(flipped)
    with pytest.raises(ModelFileError, match="history is 20, expected 5"):
        OnnxPolicy(onnx_file, policy_meta(ControllerConfig(history=5)))
    run = subprocess.run([sys.executable, "-m", "services.dqn", "--lcm-url", "memq://", "--log-level", "WARNING",
                          "--training", "false", "--onnx", str(flipped)], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1 and "checksum mismatch" in run.stderr
