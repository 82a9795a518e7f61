"""Double DQN with action branching: one shared MLP trunk, one Q head per action dimension.

Each head d has its own discrete action set (yaw-rate levels, pitch-rate levels); the heads share the
trunk and the reward, which makes the controller centralised (the paper's two-head network) without
the product of the action sets. The networks are torch modules (the checkpoint, the ONNX export); the
gradient step is services.dqn.learner's compiled one. No LCM; the same class trains on gymnasium envs
(research.dqn.gymcheck) and drives the robot (services.dqn.core).
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from torch import nn

from services.dqn.acting import epsilon_greedy
from services.dqn.config import DqnConfig, network_of
from services.runtime.modelfile import ModelFileError, check_finite, verify_file, write_checksum

CHECKPOINT_FORMAT = "aquatrack-dqn-v1"


class QNetwork(nn.Module):
    """state -> [Q_head_0(state, .), Q_head_1(state, .), ...] through a shared ReLU trunk; ``dueling``: each head
    gives advantages, Q_d = V + A_d - mean(A_d) with one value layer V shared by the heads (DqnConfig.dueling)."""

    def __init__(self, state_dim: int, n_actions: tuple[int, ...], hidden_sizes: tuple[int, ...],
                 dueling: bool = False):
        super().__init__()
        layers, width = [], state_dim
        for h in hidden_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        self.heads = nn.ModuleList(nn.Linear(width, n) for n in n_actions)
        self.value = nn.Linear(width, 1) if dueling else None

    def forward(self, state: torch.Tensor) -> list[torch.Tensor]:
        z = self.trunk(state)
        if self.value is None:
            return [head(z) for head in self.heads]
        v = self.value(z)
        advantages = [head(z) for head in self.heads]
        return [(a + v) - a.mean(dim=1, keepdim=True) for a in advantages]


class ReplayMemory:
    """Uniform experience replay (ring buffer) of (s, a per head, r, s', done)."""

    def __init__(self, capacity: int, state_dim: int, n_heads: int, seed: int):
        self.capacity = capacity
        self.states = np.zeros((capacity, state_dim), np.float32)
        self.actions = np.zeros((capacity, n_heads), np.int64)
        self.rewards = np.zeros(capacity, np.float32)
        self.next_states = np.zeros((capacity, state_dim), np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.size = 0
        self.position = 0
        self.rng = np.random.default_rng(seed)

    def add(self, state, actions, reward: float, next_state, done: bool) -> None:
        i = self.position
        self.states[i], self.actions[i], self.rewards[i] = state, actions, reward
        self.next_states[i], self.dones[i] = next_state, float(done)
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """The rows of a uniform minibatch (with replacement): what ``sample`` draws."""
        return self.rng.integers(0, self.size, size=batch_size)

    def sample(self, batch_size: int) -> tuple[torch.Tensor, ...]:
        idx = self.sample_indices(batch_size)
        return (torch.from_numpy(self.states[idx]), torch.from_numpy(self.actions[idx]),
                torch.from_numpy(self.rewards[idx]), torch.from_numpy(self.next_states[idx]),
                torch.from_numpy(self.dones[idx]))

    def to_dict(self) -> dict:
        n = self.size
        order = (np.arange(n) + (self.position if n == self.capacity else 0)) % self.capacity
        return {k: torch.from_numpy(getattr(self, k)[order].copy())
                for k in ("states", "actions", "rewards", "next_states", "dones")}

    def load_dict(self, data: dict) -> None:
        n = min(len(data["rewards"]), self.capacity)
        for k in ("states", "actions", "rewards", "next_states", "dones"):
            getattr(self, k)[:n] = data[k][-n:].numpy()
        self.size, self.position = n, n % self.capacity


class NStepReturns:
    """Turns each env's one-step transitions into n-step ones for the replay (DqnConfig.n_step).

    Per env a queue of the last n (s, a, r): when it holds n, the oldest leaves as (s_0, a_0, r_0 + gamma r_1
    + ... + gamma^(n-1) r_(n-1), s_n, False), bootstrapped with gamma^n; a transition that ends the chain
    (done) empties the queue, each queued step leaving with its return to the end and done True. A step
    whose state is not the last one's next state breaks the chain: the queue is dropped unstored (a
    non-terminal return shorter than n would need its own discount), and counted."""

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma = n, gamma
        self.queues: dict = {}
        self.last_next: dict = {}
        self.broken_chains = 0
        """Queues dropped because a chain broke without ending (none in the trainers' stacks)."""

    def add(self, env, state, actions, reward: float, next_state, done: bool) -> list[tuple]:
        """The transitions (s, a, return, s', done) this step of env ``env`` (any name unique to one env, such as
        its index) completes, oldest first."""
        queue = self.queues.setdefault(env, [])
        if queue and not np.array_equal(self.last_next[env], state):
            self.broken_chains += 1
            queue.clear()
        queue.append((state, actions, float(reward)))
        self.last_next[env] = next_state
        if done:
            out = [(s, a, self._return(queue[k:]), next_state, True) for k, (s, a, _r) in enumerate(queue)]
            queue.clear()
            return out
        if len(queue) < self.n:
            return []
        s, a, _r = queue[0]
        out = [(s, a, self._return(queue), next_state, False)]
        del queue[0]
        return out

    def _return(self, steps: list) -> float:
        total = 0.0
        for _s, _a, r in reversed(steps):
            total = r + self.gamma * total
        return total


class CheckpointError(ModelFileError):
    """A checkpoint that cannot be loaded: corrupt, another format, or made for another network."""


class DoubleDqnAgent:
    def __init__(self, state_dim: int, n_actions: tuple[int, ...], config: DqnConfig = DqnConfig()):
        self.state_dim, self.n_actions, self.config = state_dim, tuple(n_actions), config
        torch.manual_seed(config.seed)
        self.q_current = QNetwork(state_dim, self.n_actions, config.hidden_sizes, config.dueling)
        self.q_target = QNetwork(state_dim, self.n_actions, config.hidden_sizes, config.dueling)
        self.q_target.load_state_dict(self.q_current.state_dict())
        # parameter lists taken once: every per-step op below works on whole lists (foreach / fused kernels),
        # since on a CPU the cost per op, not the arithmetic, dominates a network this small
        self.current_params = list(self.q_current.parameters())
        self.target_params = list(self.q_target.parameters())
        self._optimizer: torch.optim.Adam | None = None
        self._optimizer_state: dict | None = None  # a loaded checkpoint's, until the optimizer is made
        self.memory = ReplayMemory(config.replay_size, state_dim, len(self.n_actions), config.seed)
        self.n_step = NStepReturns(config.n_step, config.gamma) if config.n_step > 1 else None
        """n-step returns before the replay (None: one-step, the paper's)."""
        self.rng = np.random.default_rng(config.seed + 1)
        self.steps = 0
        self.updates = 0
        self._phases_due = 0
        self._learner = None
        """services.dqn.learner.FusedUpdate, made on the first learning step (``_fused``)."""
        self.update = self.learn_sampled
        """The gradient step ``learn_step`` runs, ``update(memory, batch_size)``: ``learn_sampled``, or a
        trainer's wrapper around it (research.dqn.vector_train.PolyakAverage)."""
        self.last_loss = float("nan")

    @property
    def optimizer(self) -> torch.optim.Adam:
        """Adam over q_current, made on first use: torch builds an optimizer through torch._dynamo, whose
        import (about 2 s of CPU) a greedy run never needs. A loaded checkpoint's moments apply from then."""
        if self._optimizer is None:
            self._optimizer = torch.optim.Adam(self.current_params, lr=self.config.learning_rate, fused=True)
            self._apply_loaded_optimizer_state()
        return self._optimizer

    def prepare_learning(self) -> None:
        """Makes the optimizer and the learner now (the compiled kernels loaded from numba's cache), so that
        their cost never falls inside the first learning step (a lockstep service calls this before its first
        frame)."""
        self._fused().learner.compile()

    def _fused(self):
        """The learner (services.dqn.learner), made from the agent's present nets and Adam state on first use;
        the agent's nets then share its memory, so acting sees every step's weights without a copy."""
        if self._learner is None:
            from services.dqn.learner import FusedUpdate  # numba's import: learning only, not a greedy start

            self._learner = FusedUpdate(self)
        return self._learner

    def sync(self) -> None:
        """Writes the learner's Adam state and counts into the agent's optimizer (before it is saved or its
        state read); the nets need nothing, they share the learner's memory."""
        if self._learner is not None:
            self._learner.sync()

    def _apply_loaded_optimizer_state(self) -> None:
        # Adam's moments carry over, but the configured step size wins: the saved state holds the
        # learning rate of the run that made the checkpoint, which would silently replace ours
        if self._optimizer_state is not None:
            self._optimizer.load_state_dict(self._optimizer_state)
            for group in self._optimizer.param_groups:
                group["lr"] = self.config.learning_rate
            self._optimizer_state = None

    # -- acting ---------------------------------------------------------------------------------------
    def epsilon(self) -> float:
        c = self.config
        frac = min(1.0, self.steps / max(1, c.epsilon_decay_steps))
        return c.epsilon_start + frac * (c.epsilon_end - c.epsilon_start)

    @torch.no_grad()
    def q_values(self, states: np.ndarray) -> list[np.ndarray]:
        """Q values per head for a batch of states [n, state_dim]: one [n, n_actions_d] array per head."""
        return [q.numpy() for q in self.q_current(torch.as_tensor(states, dtype=torch.float32))]

    def act(self, state: np.ndarray, epsilon: float) -> tuple[np.ndarray, list[np.ndarray]]:
        """Epsilon-greedy per head: (action index per head, Q values per head)."""
        actions, qs = self.act_batch(state[np.newaxis], epsilon)
        return actions[0], [q[0] for q in qs]

    def act_batch(self, states: np.ndarray, epsilon: float) -> tuple[np.ndarray, list[np.ndarray]]:
        """``act`` for n states in one forward pass: actions [n, heads] and Q values per head [n, .].
        The exploration draws run state by state, head by head, so one state draws as ``act`` does."""
        qs = self.q_values(states)
        return epsilon_greedy(qs, self.n_actions, epsilon, self.rng), qs

    # -- learning -------------------------------------------------------------------------------------
    def learn_step(self) -> float:
        """One gradient step on a replay minibatch; returns the Huber loss summed over the heads."""
        return self.update(self.memory, self.config.batch_size)

    def learn_sampled(self, memory: ReplayMemory, batch_size: int) -> float:
        """One gradient step of the learner (services.dqn.learner: the double-DQN target per head d, y_d = r +
        gamma^n (1 - done) Q_T^d(s', argmax_a Q_C^d(s', a)) with n = 1 but for n-step returns; the Huber loss
        summed over the heads; Adam; the soft target update every ``target_update_every`` steps) on a minibatch
        sampled from ``memory``."""
        return self._fused()(memory, batch_size)

    def store(self, state, actions, reward: float, next_state, done: bool, env=0) -> None:
        """Stores one transition (one environment step of env ``env``, any name unique to one env; with n-step
        returns the transitions it
        completes); every ``train_every`` steps, once the memory holds ``learning_starts``, a learning phase
        falls due."""
        if self.n_step is None:
            self.memory.add(state, actions, reward, next_state, done)
        else:
            for transition in self.n_step.add(env, state, actions, reward, next_state, done):
                self.memory.add(*transition)
        self.steps += 1
        c = self.config
        if self.memory.size >= max(c.learning_starts, c.batch_size) and self.steps % c.train_every == 0:
            self._phases_due += 1

    def learn_if_due(self) -> int:
        """The learning phases due since the last call (``gradient_steps`` each); returns the gradient
        steps taken. Split from ``store`` so that a controller can act, publish, and learn while the
        robot executes; one stack stores one step per frame, so at most one phase is due, while a
        vectorised trainer stores N per vector step and runs all the phases they made due."""
        steps = self._phases_due * self.config.gradient_steps
        self._phases_due = 0
        for _ in range(steps):
            self.learn_step()
        return steps

    def observe(self, state, actions, reward: float, next_state, done: bool, learn: bool = True) -> None:
        """Stores one transition and learns on schedule."""
        self.store(state, actions, reward, next_state, done)
        if learn:
            self.learn_if_due()

    # -- checkpoints ----------------------------------------------------------------------------------
    def save(self, path: str | Path, include_replay: bool = False, meta: dict | None = None) -> None:
        """Writes atomically: a temporary file in the same folder, then rename over the target."""
        path = Path(path)
        self.sync()
        payload = {
            "format": CHECKPOINT_FORMAT,
            "state_dim": self.state_dim,
            "n_actions": list(self.n_actions),
            "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self.config).items()},
            "meta": meta or {},
            "q_current": self.q_current.state_dict(),
            "q_target": self.q_target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "steps": self.steps,
            "updates": self.updates,
            "replay": self.memory.to_dict() if include_replay else None,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(payload, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
            write_checksum(path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    @staticmethod
    def read_checkpoint(path: str | Path) -> dict:
        verify_file(Path(path), "DQN policy")
        try:
            payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        except Exception as exc:
            reason = (str(exc).strip().splitlines() or [""])[0]  # torch explains over many lines: the first
            raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {reason})") from None
        if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{path}: not an {CHECKPOINT_FORMAT} checkpoint")
        return payload

    def load(self, path: str | Path, expected_meta: dict | None = None, load_optimizer: bool = True) -> dict:
        """Loads weights (and replay, if saved); a clear CheckpointError names any mismatch."""
        payload = self.read_checkpoint(path)
        if payload["state_dim"] != self.state_dim or tuple(payload["n_actions"]) != self.n_actions:
            raise CheckpointError(
                f"{path}: made for state_dim {payload['state_dim']} and actions {payload['n_actions']}, "
                f"this agent has state_dim {self.state_dim} and actions {list(self.n_actions)}")
        for key, value in (expected_meta or {}).items():
            if payload["meta"].get(key) != value:
                raise CheckpointError(f"{path}: {key} is {payload['meta'].get(key)!r}, expected {value!r}")
        made = network_of(payload)
        if made["hidden_sizes"] != tuple(self.config.hidden_sizes):
            raise CheckpointError(f"{path}: hidden_sizes {list(made['hidden_sizes'])}, "
                                  f"this agent has {list(self.config.hidden_sizes)}")
        if made["dueling"] != self.config.dueling:
            raise CheckpointError(f"{path}: made with dueling {str(made['dueling']).lower()}, this agent has "
                                  f"dueling {str(self.config.dueling).lower()} (--dueling)")
        check_finite(Path(path), "network", [*payload["q_current"].values(), *payload["q_target"].values()])
        self.q_current.load_state_dict(payload["q_current"])
        self.q_target.load_state_dict(payload["q_target"])
        if load_optimizer:
            self._optimizer_state = payload["optimizer"]
            if self._optimizer is not None:
                self._apply_loaded_optimizer_state()
        self.steps, self.updates = int(payload["steps"]), int(payload["updates"])
        self._learner = None  # the next step's learner starts from the loaded nets and Adam state
        if payload.get("replay") is not None:
            self.memory.load_dict(payload["replay"])
        return payload["meta"]
