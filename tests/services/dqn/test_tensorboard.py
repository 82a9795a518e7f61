"""TensorBoard event files from the vectorised trainer and the DQN service, read back with
TensorBoard's own event reader."""
from __future__ import annotations

import subprocess
import sys

import pytest

import aquatrack
from research.dqn.vector_train import TrainerConfig, train
from services.dqn.tensorboard import BLOCK_TAGS, LearningLog
from services.runtime.channels import BLOCK_FRAMES
from tests.conftest import ROOT

pytest.importorskip("tensorboard")
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402


def scalars(folder) -> dict[str, list]:
    acc = EventAccumulator(str(folder))
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def test_trainer_writes_learning_and_episode_scalars(tmp_path):
    # event files come from the in-process trainer (the batched one refuses them: tests/research/engine/test_train.py)
    cfg = TrainerConfig(history=5, envs=2, stage1_frames=200, pretrain_steps=20, stage2_frames=600, stage3_frames=1500,
                        train_engine="inprocess")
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
    steps = [step for step, _ in events["reward/yaw"]]
    assert steps[:2] == [250, 500] and events["train/loss"]  # whole blocks at frames 250 and 500; learning on
    assert len(steps) <= 3 and all(500 < step < 750 for step in steps[2:])  # the last part block, at its end


def fake_frame(k: int):
    stats, rate = aquatrack.learner_stats_t(), aquatrack.rate_cmd_t()
    stats.updates, stats.loss, stats.epsilon, stats.reward_yaw, stats.reward_pitch = 1, 0.5, 0.1, k / 1000, 0.25
    rate.q_yaw, rate.num_q_yaw, rate.q_pitch, rate.num_q_pitch = [1.0, 2.0], 2, [3.0], 1
    return stats, rate


def test_a_run_shorter_than_one_block_still_writes_its_means_at_close(tmp_path):
    log = LearningLog(tmp_path / "short")
    for k in range(1, 101):  # 100 frames: less than one block of BLOCK_FRAMES
        log.on_frame(k, *fake_frame(k))
    log.close()
    events = scalars(tmp_path / "short")
    assert BLOCK_FRAMES > 100 and set(events) == set(BLOCK_TAGS)
    assert events["reward/yaw"] == [(100, pytest.approx(sum(range(1, 101)) / 100 / 1000))]
    assert events["q/mean_max_yaw"] == [(100, 2.0)] and events["q/mean_max_pitch"] == [(100, 3.0)]


def test_whole_blocks_then_the_part_block_at_the_last_frame(tmp_path):
    log = LearningLog(tmp_path / "long", block_frames=250)
    for k in range(1, 601):
        log.on_frame(k, *fake_frame(k))
    log.close()
    events = scalars(tmp_path / "long")
    assert [step for step, _ in events["reward/yaw"]] == [250, 500, 600]
    assert events["reward/yaw"][2][1] == pytest.approx(sum(range(501, 601)) / 100 / 1000)
    empty = LearningLog(tmp_path / "boundary", block_frames=250)
    for k in range(1, 501):
        empty.on_frame(k, *fake_frame(k))
    empty.close()  # ended on a block boundary: nothing left over, no extra point
    assert [step for step, _ in scalars(tmp_path / "boundary")["reward/yaw"]] == [250, 500]
