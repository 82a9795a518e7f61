"""Double DQN: targets and soft update by hand (on the torch reference the learner is checked against: test_learner.py),
history stacking, checkpoints, the core's transitions."""
import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from services.dqn.agent import CheckpointError, DoubleDqnAgent, DqnConfig
from services.dqn.core import ControllerConfig, DqnCore
from services.dqn.reward import RewardConfig, reward_terms
from services.dqn.state import HistoryState
from tests.conftest import ROOT
from tests.helpers import tracks_msg
from tests.services.dqn import torch_update


def tiny_agent(**kw):
    return DoubleDqnAgent(2, (3, 2), DqnConfig(hidden_sizes=(4,), **kw))


def set_heads(agent, net, yaw_q, pitch_q):
    """Makes a network output fixed Q values per next state: trunk zero, head biases per state is not
    possible, so give the heads state-dependent weights through an identity-like trunk."""
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        net.trunk[0].weight[:2, :2] = torch.eye(2)  # z = relu(s) on the first two units
        net.heads[0].weight[:, :2] = torch.tensor(yaw_q, dtype=torch.float32).T
        net.heads[1].weight[:, :2] = torch.tensor(pitch_q, dtype=torch.float32).T


def test_double_dqn_target_by_hand():
    agent = tiny_agent(gamma=0.9)
    # next states are one-hot, so Q(s'_i, a) = column i of the tables below
    set_heads(agent, agent.q_current, yaw_q=[[1.0, 5.0, 2.0], [3.0, 0.0, 4.0]], pitch_q=[[0.0, 1.0], [2.0, 1.0]])
    set_heads(agent, agent.q_target, yaw_q=[[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]], pitch_q=[[7.0, 8.0], [9.0, 6.0]])
    next_states = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    rewards = torch.tensor([1.0, 2.0])
    dones = torch.tensor([0.0, 1.0])
    yaw_t, pitch_t = torch_update.td_targets(agent, rewards, next_states, dones)
    # s'_0: current argmax yaw = 1 (5.0) -> target 20; pitch argmax = 1 (1.0) -> target 8
    # s'_1 is terminal: target = reward
    assert yaw_t.tolist() == pytest.approx([1.0 + 0.9 * 20.0, 2.0])
    assert pitch_t.tolist() == pytest.approx([1.0 + 0.9 * 8.0, 2.0])
    # plain DQN would have taken max of the target net (30 and 8): double DQN differs on yaw
    assert yaw_t[0] != pytest.approx(1.0 + 0.9 * 30.0)


def test_n_step_target_bootstraps_with_gamma_to_the_n():
    agent = tiny_agent(gamma=0.9, n_step=3)
    set_heads(agent, agent.q_current, yaw_q=[[1.0, 5.0, 2.0], [3.0, 0.0, 4.0]], pitch_q=[[0.0, 1.0], [2.0, 1.0]])
    set_heads(agent, agent.q_target, yaw_q=[[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]], pitch_q=[[7.0, 8.0], [9.0, 6.0]])
    yaw_t, _pitch_t = torch_update.td_targets(agent, torch.tensor([1.0]), torch.tensor([[1.0, 0.0]]),
                                             torch.tensor([0.0]))
    assert yaw_t.tolist() == pytest.approx([1.0 + 0.9 ** 3 * 20.0])


def test_n_step_returns_by_hand():
    """Two envs interleaved, n = 3, gamma 0.5: env 0 runs 4 steps then ends (done); env 1 breaks its chain."""
    agent = tiny_agent(gamma=0.5, n_step=3, replay_size=64)
    s = [np.array([k, 0.0], np.float32) for k in range(10)]
    agent.store(s[0], [0, 0], 1.0, s[1], False, env=0)
    agent.store(s[5], [1, 1], 8.0, s[6], False, env=1)
    agent.store(s[1], [1, 0], 2.0, s[2], False, env=0)
    assert agent.memory.size == 0  # nothing holds 3 steps yet
    agent.store(s[2], [2, 1], 4.0, s[3], False, env=0)
    # env 0's first 3-step transition: s0, a0, 1 + 0.5 * 2 + 0.25 * 4 = 3, s3, not done
    assert agent.memory.size == 1
    assert agent.memory.states[0].tolist() == s[0].tolist() and agent.memory.next_states[0].tolist() == s[3].tolist()
    assert agent.memory.rewards[0] == pytest.approx(3.0) and agent.memory.dones[0] == 0.0
    assert agent.memory.actions[0].tolist() == [0, 0]
    agent.store(s[7], [0, 1], 1.0, s[8], False, env=1)  # env 1: s7 is not s6, its queue is dropped
    assert agent.n_step.broken_chains == 1
    agent.store(s[3], [0, 1], 8.0, np.zeros(2, np.float32), True, env=0)
    # the end flushes env 0's queue (s1, s2, s3) with returns to the end, all done:
    # s1: 2 + 0.5 * 4 + 0.25 * 8 = 6; s2: 4 + 0.5 * 8 = 8; s3: 8
    assert agent.memory.size == 4
    assert agent.memory.rewards[1:4].tolist() == pytest.approx([6.0, 8.0, 8.0])
    assert agent.memory.dones[1:4].tolist() == [1.0, 1.0, 1.0]
    assert [row[0] for row in agent.memory.states[1:4].tolist()] == [1.0, 2.0, 3.0]
    assert agent.steps == 6  # environment steps, not stored transitions, drive the schedule


def test_dueling_heads_by_hand(tmp_path):
    """Q_d = (A_d + V) - mean(A_d): advantages [1, 5, 3] and [2, 0] with V = 10 give [8, 12, 10] and [11, 9]."""
    agent = tiny_agent(dueling=True)
    set_heads(agent, agent.q_current, yaw_q=[[1.0, 5.0, 3.0], [0.0, 0.0, 0.0]], pitch_q=[[2.0, 0.0], [0.0, 0.0]])
    with torch.no_grad():
        agent.q_current.value.weight.zero_()
        agent.q_current.value.bias.fill_(10.0)
    yaw, pitch = agent.q_values(np.array([[1.0, 0.0]], np.float32))
    assert yaw.tolist() == [[8.0, 12.0, 10.0]] and pitch.tolist() == [[11.0, 9.0]]
    agent.save(tmp_path / "dueling.pt")
    with pytest.raises(CheckpointError, match="dueling true, this agent has dueling false"):
        tiny_agent().load(tmp_path / "dueling.pt")
    tiny_agent().save(tmp_path / "plain.pt")
    with pytest.raises(CheckpointError, match="dueling false, this agent has dueling true"):
        tiny_agent(dueling=True).load(tmp_path / "plain.pt")


def test_soft_update_by_hand():
    agent = tiny_agent(tau=0.25)
    with torch.no_grad():
        for p in agent.q_current.parameters():
            p.fill_(2.0)
        for p in agent.q_target.parameters():
            p.fill_(-2.0)
    torch_update.soft_update(agent)
    for p in agent.q_target.parameters():
        assert torch.allclose(p, torch.full_like(p, 0.25 * 2.0 + 0.75 * -2.0))


def test_learn_step_moves_q_toward_target():
    agent = DoubleDqnAgent(2, (2,), DqnConfig(hidden_sizes=(8,), learning_rate=1e-2, batch_size=4, gamma=0.0,
                                              learning_starts=4))
    for _ in range(8):
        agent.observe(np.array([1.0, 0.0]), np.array([1]), 1.0, np.array([0.0, 1.0]), False, learn=False)
    before = agent.q_values(np.array([[1.0, 0.0]], np.float32))[0][0, 1]
    for _ in range(200):
        agent.learn_step()
    after = agent.q_values(np.array([[1.0, 0.0]], np.float32))[0][0, 1]
    assert abs(after - 1.0) < 0.05 < abs(before - 1.0)


def test_history_stacking_shifts_states_and_actions():
    h = HistoryState(history=3, area_scale=0.1, speed_scale_m_s=1.0, rate_scale_rad_s=0.5)
    first = h.push(0.1, 0.2, 0.05, 0.4, 0.25, -0.5)
    step = [0.1, 0.2, 0.5, 0.4, 0.5, -1.0]  # area / 0.1, rates / 0.5
    assert first.tolist() == pytest.approx(step * 3)
    h.push(0.3, 0.0, 0.02, 0.6, 0.0, 0.5)
    third = h.push(-0.2, -0.1, 0.01, 0.2, -0.5, 0.0)
    np.testing.assert_allclose(third.reshape(3, 6), [step, [0.3, 0.0, 0.2, 0.6, 0.0, 1.0],
                                                     [-0.2, -0.1, 0.1, 0.2, -1.0, 0.0]], rtol=1e-6)
    h.reset()
    assert h.push(0.0, 0.0, 0.0, 0.0, 0.0, 0.0).tolist() == [0.0] * 18


def test_reward_is_the_papers_formula():
    ry, rp = reward_terms(0.1, -0.3, 0.9, False, RewardConfig())
    assert ry == pytest.approx(0.1 / (0.1 + 0.1)) and rp == pytest.approx(0.1 / (0.3 + 0.1))
    ry, rp = reward_terms(0.0, 0.0, 0.8, False, RewardConfig(confidence_weight=1.0))
    assert ry + rp == pytest.approx(2.0 + 0.8)
    assert sum(reward_terms(0.0, 0.0, 1.0, True, RewardConfig(lost_penalty=-2.0))) == -2.0


def test_checkpoint_round_trip_corrupt_and_mismatch(tmp_path):
    agent = tiny_agent()
    for i in range(10):
        agent.observe(np.array([i, 0.0]), np.array([1, 0]), float(i), np.array([0.0, i]), False, learn=False)
    path = tmp_path / "policy.pt"
    agent.save(path, include_replay=True, meta={"history": 5})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt", "policy.pt.sha256"]  # no temp file left
    other = tiny_agent()
    assert other.load(path, expected_meta={"history": 5}) == {"history": 5}
    for a, b in zip(agent.q_current.parameters(), other.q_current.parameters()):
        assert torch.equal(a, b)
    assert other.memory.size == 10 and other.memory.rewards[:10].tolist() == list(range(10))
    with pytest.raises(CheckpointError, match="history is 5, expected 20"):
        tiny_agent().load(path, expected_meta={"history": 20})
    with pytest.raises(CheckpointError, match="actions \\[3, 2\\].*actions \\[5, 2\\]"):
        DoubleDqnAgent(2, (5, 2), DqnConfig(hidden_sizes=(4,))).load(path)
    corrupt = tmp_path / "corrupt.pt"  # truncated, and no checksum beside it
    corrupt.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        tiny_agent().load(corrupt)


def test_core_learns_from_the_executed_action_and_ends_on_loss():
    import aquatrack

    core = DqnCore(ControllerConfig(history=2, n_yaw_levels=5, n_pitch_levels=5), DqnConfig(hidden_sizes=(8,)),
                   RewardConfig())
    cmd0, _ = core.step(tracks_msg(0, xc=0.2, yc=0.1))
    executed = aquatrack.robot_cmd_t()
    executed.frame_seq, executed.yaw_rate_rad_s, executed.pitch_rate_rad_s = 0, -0.26, 0.5  # PID drove, not DQN
    core.on_executed(executed)
    core.step(tracks_msg(1, xc=0.1, yc=0.0))
    mem = core.agent.memory
    assert mem.size == 1
    assert mem.actions[0].tolist() == [1, 4]  # nearest levels of (-0.26, 0.5) in linspace(-0.5, 0.5, 5)
    assert mem.rewards[0] == pytest.approx(sum(reward_terms(0.1, 0.0, 0.9, False, RewardConfig())))
    assert mem.states[0].reshape(2, 6)[1, :2].tolist() == pytest.approx([0.2, 0.1])
    assert mem.next_states[0].reshape(2, 6)[1].tolist()[4:] == pytest.approx([-0.26 / 0.5, 1.0])
    lost, _ = core.step(tracks_msg(2, lost=True))
    assert not lost.valid and mem.size == 2 and mem.dones[1] == 1.0 and mem.rewards[1] == -1.0
    assert cmd0.num_q_yaw == 5 and math.isfinite(cmd0.q_yaw[0])


def test_core_learns_after_the_command_not_before():
    """step() only stores; learn() takes the due gradient step once, so the published command of a frame
    never waits for learning; evaluation (training False) never learns."""
    core = DqnCore(ControllerConfig(history=2), DqnConfig(hidden_sizes=(8,), learning_starts=1, batch_size=1),
                   RewardConfig())
    core.step(tracks_msg(0, xc=0.2))
    core.step(tracks_msg(1, xc=0.1))
    before = [p.clone() for p in core.agent.current_params]
    assert core.agent.memory.size == 1 and core.agent.updates == 0
    assert core.learn() == 1 and core.agent.updates == 1
    assert any(not torch.equal(a, b) for a, b in zip(before, core.agent.current_params))
    assert core.learn() == 0  # due once per stored step
    greedy = DqnCore(ControllerConfig(history=2, training=False),
                     DqnConfig(hidden_sizes=(8,), learning_starts=1, batch_size=1), RewardConfig())
    greedy.step(tracks_msg(0, xc=0.2))
    greedy.step(tracks_msg(1, xc=0.1))
    assert greedy.agent.memory.size == 0 and greedy.learn() == 0


def test_learning_curve_episodes_by_hand():
    """Visible 5, lost 3 (> limit 2: episode of 5 ends, reset), visible 4, lost 1, visible 2 (unfinished)."""
    from research.dqn.learning_curve import run

    pattern = [False] * 5 + [True] * 3 + [False] * 4 + [True] + [False] * 2

    class FakeStack:
        def __init__(self):
            self.k, self.resets = 0, []
            self.sim = self

        def step(self):
            lost = pattern[self.k]
            self.k += 1
            return tracks_msg(self.k, lost=lost), None, None

        def reset(self, seed):
            self.resets.append((self.k, seed))

    stack = FakeStack()
    assert run(stack, len(pattern), lost_frames=2, seed=7) == [(0, 5)]
    assert stack.resets == [(8, 8)]


@pytest.mark.parametrize("made_before_load", [False, True])
def test_configured_learning_rate_wins_over_the_checkpoints_optimizer_state(tmp_path, made_before_load):
    """A checkpoint saved at lr 1e-4, loaded by agents configured at 1e-4 and 1e-5: the same Adam state
    and batch, so the first update differs exactly by the ratio of the configured step sizes; whether the
    optimizer was made before the load (a learning service) or is made after it (on first use)."""
    trained = tiny_agent(learning_rate=1e-4, batch_size=4)
    for i in range(12):
        trained.observe(np.array([i, 1.0]), np.array([i % 3, i % 2]), float(i % 4), np.array([1.0, i]), False,
                        learn=False)
    trained.learn_step()  # gives the saved optimizer state moments and a step count
    path = tmp_path / "policy.pt"
    trained.save(path, include_replay=True)
    deltas = {}
    for lr in (1e-4, 1e-5):
        agent = tiny_agent(learning_rate=lr, batch_size=4)
        if made_before_load:
            agent.prepare_learning()
        agent.load(path)
        assert [g["lr"] for g in agent.optimizer.param_groups] == [lr]
        assert agent.optimizer.state_dict()["state"][0]["step"] == 1  # Adam's moments did carry over
        before = [p.detach().clone() for p in agent.q_current.parameters()]
        agent.memory.rng = np.random.default_rng(0)  # the same minibatch for both
        agent.learn_step()
        deltas[lr] = torch.cat([(p.detach() - b).flatten() for p, b in zip(agent.q_current.parameters(), before)])
    ratio = deltas[1e-5].norm() / deltas[1e-4].norm()
    assert float(ratio) == pytest.approx(0.1, rel=1e-2)  # float32 rounding of the small steps; the bug gave 1


def test_greedy_evaluation_neither_learns_nor_explores():
    """training False: weights bit-identical after 300 frames (lost ones too), no replay, epsilon 0 even
    with a configured epsilon of 1, and every action the argmax of its Q-values."""
    dqn = DqnConfig(hidden_sizes=(8,), learning_starts=1, batch_size=1, epsilon_start=1.0, epsilon_end=1.0)
    core = DqnCore(ControllerConfig(history=3, training=False), dqn, RewardConfig())
    before = [p.detach().clone() for p in core.agent.current_params + core.agent.target_params]
    rng = np.random.default_rng(5)
    for seq in range(300):
        cmd, stats = core.step(tracks_msg(seq, xc=float(rng.uniform(-1, 1)), yc=float(rng.uniform(-1, 1)),
                                          lost=seq % 50 == 49))
        assert core.learn() == 0 and stats.epsilon == 0.0
        if cmd.valid:
            assert cmd.yaw_action == int(np.argmax(cmd.q_yaw)) and cmd.pitch_action == int(np.argmax(cmd.q_pitch))
    after = core.agent.current_params + core.agent.target_params
    assert all(torch.equal(a, b) for a, b in zip(before, after))
    assert core.agent.memory.size == 0 and core.agent.updates == 0


def test_a_greedy_agent_never_imports_torch_dynamo(tmp_path):
    """Acting from a loaded policy makes no optimizer: torch makes one through torch._dynamo, about 2 s of
    import that every greedy stack's start would wait for; learning makes it."""
    path = tmp_path / "policy.pt"
    tiny_agent().save(path)
    script = ("import sys, numpy as np\n"
              "from services.dqn.agent import DoubleDqnAgent, DqnConfig\n"
              "agent = DoubleDqnAgent(2, (3, 2), DqnConfig(hidden_sizes=(4,)))\n"
              f"agent.load({str(path)!r}); agent.act(np.zeros(2), epsilon=0.0)\n"
              "print('torch._dynamo' in sys.modules)\n"
              "agent.prepare_learning(); print('torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "True"]


def test_the_dqn_service_runs_a_checkpoint_with_the_network_it_was_trained_with(tmp_path):
    """A dueling checkpoint of other trunk widths, given to the service with --checkpoint alone (no --dueling, no
    --hidden-sizes): the service builds that network, and acts on the recorded log as with the flags spelled out."""
    from services.dqn.core import policy_meta
    from tests.replay.harness import LOGS, replay

    agent = DoubleDqnAgent(120, (9, 9), DqnConfig(dueling=True, hidden_sizes=(64, 32), seed=3))
    agent.save(tmp_path / "dueling.pt", meta=policy_meta(ControllerConfig(history=20)))
    base = ["--training", "false", "--checkpoint", str(tmp_path / "dueling.pt"), "--history", "20"]

    def rates(args):
        return [(m["valid"], m["yaw_action"], m["pitch_action"], m["q_yaw"]) for n, m in
                replay("dqn", LOGS / "sim_oracle.lcmlog", args) if n == "DQN_RATE"]

    alone = rates(base)
    assert sum(valid for valid, *_ in alone) > 100
    assert alone == rates([*base, "--dueling", "true", "--hidden-sizes", "64", "32"])
