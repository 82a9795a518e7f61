"""The vectorised trainer: its stacks are the single in-process stack, transition for transition, and
the in-process stage 1 stores the transitions the bus curriculum's pre-training reads from its log."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import torch

from research.dqn.pretrain import replay_logs
from research.dqn.vector_train import TrainerConfig, VectorStacks, agent_for, stack_config, train
from research.harness.inprocess import InProcessStack
from services.dqn.agent import DqnConfig
from services.dqn.config import ROBOT_DQN_DEFAULTS
from services.dqn.core import ControllerConfig, DqnCore
from services.mux.core import MuxConfig
from services.pid.core import PidConfig
from tests.helpers import assert_float32_close

FIELDS = ("states", "actions", "rewards", "next_states", "dones")


def memory(agent, rows=slice(None)) -> dict:
    n = agent.memory.size
    return {k: getattr(agent.memory, k)[:n][rows] for k in FIELDS}


def single_run(cfg, frames: int, agent=None):
    core = DqnCore(cfg.controller, cfg.dqn, cfg.reward, agent)
    stack = InProcessStack(cfg, core)
    for _ in range(frames):
        stack.step()
    stack.close()
    return core.agent


def test_one_stack_of_the_trainer_is_the_single_stack_learning_included():
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "learning_starts": 100, "learning_rate": 1e-3, "seed": 3})
    cfg = stack_config(ControllerConfig(history=5), dqn, MuxConfig(mode="shared"), PidConfig(), "random", 7)
    single = single_run(cfg, 400)
    vec = VectorStacks([cfg], DqnCore(cfg.controller, dqn, cfg.reward).agent)
    for _ in range(400):
        vec.step()
    vec.close()
    assert vec.episodes == []  # no restart: both runs are one episode of 400 frames
    assert single.updates == vec.agent.updates > 250
    a, b = memory(single), memory(vec.agent)
    assert len(a["rewards"]) == len(b["rewards"]) > 350
    for k in FIELDS:
        assert np.array_equal(a[k], b[k]), k
    for p, q in zip(single.q_current.parameters(), vec.agent.q_current.parameters()):
        assert torch.equal(p, q)


def test_stacks_side_by_side_each_give_their_single_stack_transitions():
    """Greedy, no learning: two stacks acting in one batch store together what each stores alone (the
    batch changes neither the states nor the chosen actions); untrained weights, so the targets are
    lost and restarted too."""
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "epsilon_start": 0.0, "epsilon_end": 0.0, "learning_starts": 10**9,
                       "seed": 5})
    cfgs = [stack_config(ControllerConfig(history=10), dqn, MuxConfig(mode="rl_only"), PidConfig(), "random", s)
            for s in (11, 12)]
    shared = DqnCore(cfgs[0].controller, dqn, cfgs[0].reward).agent
    weights = {k: v.clone() for k, v in shared.q_current.state_dict().items()}
    vec = VectorStacks(cfgs, shared, learn=False)
    for _ in range(300):
        vec.step()
    vec.close()
    alone_rows = []
    for cfg in cfgs:
        alone = DqnCore(cfg.controller, dqn, cfg.reward).agent
        alone.q_current.load_state_dict(weights)
        alone_rows += transition_rows(single_run(cfg, 300, alone))
    assert len(alone_rows) > 400
    assert sorted(alone_rows) == sorted(transition_rows(shared))


def transition_rows(agent) -> list[bytes]:
    """Each stored transition as one byte string, to compare stores of interleaved stacks as multisets."""
    m = memory(agent)
    flat = np.concatenate([m["states"], m["actions"], m["rewards"][:, None], m["next_states"], m["dones"][:, None]],
                          axis=1).astype(np.float64)
    return [row.tobytes() for row in flat]


def test_in_process_stage1_stores_what_pretraining_reads_from_the_bus_log(udpm_url, tmp_path):
    """The bus curriculum's stage 1 (the launcher, PID with random setpoints) recorded and replayed by
    research.dqn.pretrain gives the transitions the trainer's stage-1 stack stores for the same seed."""
    seed, frames = 4, 300
    subprocess.run([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--quiet", "--mode", "pid_only",
                    "--random-setpoints", "--training", "false", "--policy", "none", "--frames", str(frames),
                    "--seed", str(seed), "--report-dir", str(tmp_path / "stage1")], check=True, timeout=120)
    controller = ControllerConfig(history=5, training=True, stage=1)
    collect = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "replay_size": 10_000, "learning_starts": 10**12, "seed": seed})
    from_log = DqnCore(controller, collect, stack_config(controller, collect, MuxConfig(), PidConfig(), "random",
                                                           seed).reward)
    replay_logs(from_log, [tmp_path / "stage1" / "run.lcmlog"])
    cfg = stack_config(controller, collect, MuxConfig(mode="pid_only"), PidConfig(random_setpoints=True), "random", seed)
    in_process = single_run(cfg, frames)
    a, b = memory(from_log.agent), memory(in_process)
    assert len(a["rewards"]) == len(b["rewards"]) > frames // 2, logged_frames(tmp_path / "stage1" / "run.lcmlog")
    for k in FIELDS:
        assert np.shape(a[k]) == np.shape(b[k]), k
        assert_float32_close(a[k], b[k])


def logged_frames(path) -> str:
    """Which frames the log's TRACKS, PID_SPEED and ROBOT_CMD (what pre-training reads) hold: a failure's
    evidence of a message the recording lost."""
    import lcm

    import aquatrack
    from services.runtime import channels as ch

    types = {ch.TRACKS: aquatrack.track_list_t, ch.PID_SPEED: aquatrack.speed_cmd_t, ch.ROBOT_CMD: aquatrack.robot_cmd_t}
    seen: dict[str, set] = {name: set() for name in types}
    for event in lcm.EventLog(str(path), "r"):
        if event.channel in types:
            seen[event.channel].add(types[event.channel].decode(event.data).frame_seq)
    top = max((max(v) for v in seen.values() if v), default=0)
    return "; ".join(f"{name}: {len(v)} frames, missing {sorted(set(range(top + 1)) - v)[:20]}"
                     for name, v in seen.items())


def test_train_writes_the_stages_resumes_and_its_policy_loads_as_the_service_loads_it(tmp_path):
    cfg = TrainerConfig(history=5, envs=2, batch_size=32, train_every=2, stage1_frames=200, pretrain_steps=20,
                        stage2_frames=400, stage3_frames=400)
    report = train(cfg, tmp_path)
    assert [report[s]["frames"] for s in ("stage1", "stage2", "stage3")] == [200, 400, 400]
    assert report["stage3"]["updates"] > report["stage2"]["updates"] > report["pretrain"]["steps"] - 1
    stamp = (tmp_path / "stage3.pt").stat().st_mtime_ns
    again = train(cfg, tmp_path)  # every checkpoint exists: nothing reruns
    assert (tmp_path / "stage3.pt").stat().st_mtime_ns == stamp and again["stage3"] == report["stage3"]
    controller = ControllerConfig(history=5, training=False)
    agent = agent_for(controller, DqnConfig(**ROBOT_DQN_DEFAULTS), tmp_path / "stage3.pt")
    assert agent.updates == report["stage3"]["updates"]
    assert json.loads((tmp_path / "train.json").read_text())["config"]["envs"] == 2


def test_bus_stack_learns_what_the_in_process_stack_learns_on_a_short_run(udpm_url, tmp_path):
    """Shared control, fresh seeded weights, learning online: the bus stack in lockstep (every service its
    own process) ends with the weights the in-process stack ends with for the same seed, to float
    rounding: the bus curriculum and the trainers learn alike."""
    seed, frames = 5, 400
    policy = tmp_path / "bus.pt"
    subprocess.run([sys.executable, "-m", "services.launcher", "--lcm-url", udpm_url, "--quiet", "--no-record",
                    "--mode", "shared", "--policy", "none", "--training", "true", "--save-policy", str(policy),
                    "--frames", str(frames), "--seed", str(seed), "--report-dir", str(tmp_path / "run")],
                   check=True, timeout=180)
    controller = ControllerConfig(history=20, training=True)
    dqn = DqnConfig(**{**ROBOT_DQN_DEFAULTS, "seed": seed})
    cfg = stack_config(controller, dqn, MuxConfig(mode="shared"), PidConfig(), "random", seed)
    in_process = single_run(cfg, frames)
    bus = agent_for(controller, dqn, policy)
    assert bus.steps == in_process.steps and bus.updates == in_process.updates > 100
    for p, q in zip(bus.q_current.parameters(), in_process.q_current.parameters()):
        assert_float32_close(p.detach().numpy(), q.detach().numpy())
