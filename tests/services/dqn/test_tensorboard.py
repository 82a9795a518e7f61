"""TensorBoard event files from the vectorised trainer and the DQN service, read back with
TensorBoard's own event reader."""
from __future__ import annotations

import subprocess
import sys

import pytest

from research.dqn.vector_train import TrainerConfig, train
from tests.conftest import ROOT

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402


def scalars(folder) -> dict[str, list]:
    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_trainer_writes_learning_and_episode_scalars(tmp_path):
    cfg = TrainerConfig(history=5, envs=2, stage1_frames=200, pretrain_steps=20, stage2_frames=600, stage3_frames=1500)
    train(cfg, tmp_path, tensorboard=True)
    stage3 = scalars(tmp_path / "tensorboard" / "stage3")
    for tag in ("train/loss", "q/mean_max_yaw", "q/mean_max_pitch", "train/epsilon", "reward/yaw", "reward/pitch"):
        assert tag in stage3 and stage3[tag], tag
    assert [step for step, _ in stage3["reward/yaw"]] == list(range(250, 1501, 250))
    assert all(-0.5 <= v <= 1.0 for _, v in stage3["reward/yaw"])  # a lost frame scores lost_penalty / 2 = -0.5
    assert all(0.0 < v <= 0.2 for _, v in stage3["train/epsilon"])  # the robot defaults' 0.2 -> 0.02
    if "episode/tracking_length" in stage3:  # untrained policies lose the target: episodes end
        assert all(v >= 0 for _, v in stage3["episode/tracking_length"])
        assert all(0.0 <= v <= 1.0 for _, v in stage3["episode/dqn_share"])


def test_launcher_tensorboard_flag_makes_the_dqn_service_write_events(udpm_url, tmp_path):
    run = subprocess.run([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--quiet", "--no-record",
                          "--mode", "shared", "--frames", "600", "--tensorboard", "--report-dir", str(tmp_path / "run")],
                         cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert run.returncode == 0, run.stderr[-2000:]
    events = scalars(tmp_path / "run" / "tensorboard")
    assert len(events["reward/yaw"]) == 2 and events["train/loss"]  # frames 250 and 500; learning on
