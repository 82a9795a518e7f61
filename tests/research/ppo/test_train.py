"""PPO trained to plateau on the batched engine (research/ppo/train.py) at toy sizes: the export acts as the
model does, a resumed run ends where an uninterrupted one does, the budget and the residual's settings hold."""
from __future__ import annotations

import json

import numpy as np
import pytest

from research.ppo import train as ppo
from services.dqn.rate_policy import OnnxRatePolicy

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TOY = ["--envs", "4", "--n-steps", "32", "--batch-size", "64", "--n-epochs", "2", "--block-rollouts", "2",
       "--validation-frames", "20"]


def run(out, *extra) -> int:
    return ppo.main(["--out", str(out), "--seed", "3", *TOY, *extra])


def test_the_export_acts_as_the_model_and_a_resumed_run_ends_where_one_run_does(tmp_path):
    from stable_baselines3 import PPO

    assert run(tmp_path / "once", "--max-blocks", "2", "--budget-frames", "100000") == 0
    assert run(tmp_path / "resumed", "--max-blocks", "1", "--budget-frames", "100000") == 0
    assert run(tmp_path / "resumed", "--max-blocks", "2", "--budget-frames", "100000") == 0
    once, resumed = (json.loads((tmp_path / d / "train.json").read_text()) for d in ("once", "resumed"))
    assert [b["frames"] for b in once["blocks"]] == [b["frames"] for b in resumed["blocks"]] == [256, 512]
    assert [b["objective"] for b in once["blocks"]] == [b["objective"] for b in resumed["blocks"]]
    obs = np.random.default_rng(0).normal(size=(50, 120)).astype(np.float32)
    a, b = (OnnxRatePolicy(tmp_path / d / "block-512.onnx").actions(obs) for d in ("once", "resumed"))
    assert np.array_equal(a, b)
    model = PPO.load(tmp_path / "once" / "block-512.zip", device="cpu")
    expected, _ = model.predict(obs, deterministic=True)
    assert np.abs(a - expected).max() <= 1e-5 and a.shape == (50, 2) and np.abs(a).max() <= 1.0
    assert once["stopped"] == "blocks" and (tmp_path / "once" / "policy.onnx.sha256").is_file()


def test_the_budget_counts_validation_and_a_poor_one_is_a_one_line_error(tmp_path, capsys):
    # a block is 256 training and 100 x 20 validation frames: 2,256; 5,000 affords two, not three
    assert run(tmp_path / "a", "--budget-frames", "5000") == 0
    report = json.loads((tmp_path / "a" / "train.json").read_text())
    assert len(report["blocks"]) == 2 and report["stopped"] == "budget" and report["frames_simulated"] == 512 + 4000
    assert run(tmp_path / "b", "--budget-frames", "2000") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "leaves no block" in err[0]
    assert run(tmp_path / "a", "--budget-frames", "5000", "--gamma", "0.9") == 2  # not the run it holds
    assert "another configuration" in capsys.readouterr().err


def test_a_residual_policy_says_what_it_is_and_sees_the_pid(tmp_path, capsys):
    assert run(tmp_path / "r", "--kind", "residual", "--bound", "0.25", "--max-blocks", "1") == 0
    policy = OnnxRatePolicy(tmp_path / "r" / "policy.onnx")
    assert (policy.kind, policy.bound, policy.observation_dim) == ("residual", 0.25, 122)
    assert run(tmp_path / "bad", "--kind", "residual", "--bound", "1.5") == 2
    assert "--bound 1.5" in capsys.readouterr().err


def test_each_block_resets_its_envs_on_the_blocks_own_seeds(tmp_path, monkeypatch):
    """SB3 seeds the env with the model's seed when it makes or loads a model; the trainer's block seeds must win:
    block k's envs start on TRAIN_SEED_BASE (seed + 1) + 1000 k + i."""
    from research.engine import vector_env

    seen = []
    reset = vector_env.AquaTrackVectorEnv.reset

    def recording(self, *, seed=None, options=None):
        seen.append(seed)
        return reset(self, seed=seed, options=options)

    monkeypatch.setattr(vector_env.AquaTrackVectorEnv, "reset", recording)
    assert run(tmp_path / "s", "--max-blocks", "2", "--budget-frames", "100000") == 0
    assert seen == [ppo.TRAIN_SEED_BASE * 4 + 0, ppo.TRAIN_SEED_BASE * 4 + 1000]  # seed 3: base x (3 + 1)
