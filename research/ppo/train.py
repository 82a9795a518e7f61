"""PPO on the batched engine (Stable-Baselines3, research/engine/vector_env.py), trained to plateau under a frame
budget as benchmark 2's learned arms are (results/benchmark2/PLAN.md): the rate policy "direct" (arm 5, PPO
with continuous rate actions) or "residual" (arm 4, the tuned PID's rates plus a bounded correction).

    .venv/bin/python -m research.ppo.train --out runs/ppo-s10 --seed 10 [--kind residual --bound 0.25]

Training runs in blocks of whole rollouts; after each block the policy is saved (OUT/block-<frames>.zip, SB3's
file with its sha256) and exported (OUT/block-<frames>.onnx: the deterministic actor, observation -> action in
[-1, 1], services/dqn/rate_policy.py's format), and the export is scored greedily on the validation set
(research.engine.plateau, the plan's objective) on the batched engine, as the DQN arms' checkpoints are. The
patience rule or the budget (training and validation frames together) ends the run; OUT/policy.onnx is the
best block's export. Each block starts from the last one's saved model on envs reset with the block's own
seeds and the random generators seeded per block, so an interrupted run goes on from its last block and ends
where an uninterrupted one does. OUT/train.json records every block.
"""
from __future__ import annotations

import dataclasses
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from research.engine import plateau
from research.engine.levels import BENCHMARK2_TRAINING_LEVELS, unknown_levels
from research.engine.vector_env import AquaTrackVectorEnv, as_sb3
from services.dqn import rate_policy
from services.dqn.config import PAPER_BEST_HISTORY
from services.dqn.core import ControllerConfig, policy_meta
from services.dqn.state import FEATURES
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.config import HelpFormatter, add_config_args, config_from_args, param
from services.runtime.modelfile import verify_file, write_checksum

TRAIN_SEED_BASE = 300_000
"""Training scenario seeds: TRAIN_SEED_BASE (seed + 1) + 1000 block + env (s mod 1000 < 500: no validation or
evaluation seed)."""


@dataclass(frozen=True)
class PpoConfig:
    kind: str = param("direct", "the rate policy: direct (the action is the rate command) or residual (a correction "
                                "added to the tuned PID's rates)", choices=rate_policy.KINDS)
    bound: float = param(0.25, "residual: the correction's largest size, a fraction of the rate limit [-]")
    history: int = param(PAPER_BEST_HISTORY, "stacked steps H of the observed history state [steps]")
    seed: int = param(0, "training seed: network init, action sampling, minibatches and the scenario seeds [-]")
    envs: int = param(64, "envs stepped side by side, env i at level i mod len(levels) [count]")
    levels: tuple[str, ...] = param(BENCHMARK2_TRAINING_LEVELS, "training levels (research/engine/levels.py)")
    n_steps: int = param(256, "frames of each env per rollout [frames]")
    batch_size: int = param(4096, "minibatch [transitions]")
    n_epochs: int = param(10, "passes over each rollout [-]")
    learning_rate: float = param(3e-4, "Adam step size [-] (SB3's default)")
    gamma: float = param(0.98, "discount [-] (a 50-frame horizon, 2 s)")
    gae_lambda: float = param(0.95, "GAE lambda [-] (SB3's default)")
    clip_range: float = param(0.2, "PPO's ratio clip [-] (SB3's default)")
    ent_coef: float = param(0.0, "entropy bonus [-] (SB3's default)")
    hidden_sizes: tuple[int, ...] = param((128, 128), "widths of the actor's and of the critic's layers [-] (the "
                                                      "DQN's trunk)")
    block_rollouts: int = param(61, "rollouts between checkpoints [count]; 61 x 256 x 64 = 999,424 frames")
    max_blocks: int = param(0, "blocks at most [count]; 0: until patience or budget")
    patience: int = param(3, "checkpoints without improvement that end training [count]")
    validation: str = param("benchmark2", "validation set and objective (research.engine.plateau VALIDATION_DESIGNS)",
                            choices=tuple(plateau.VALIDATION_DESIGNS))
    validation_frames: int = param(plateau.VALIDATION_FRAMES, "frames of each validation trial [frames]")
    budget_frames: int = param(8_000_000, "the run's budget, training and validation frames together [frames]: no "
                                          "block runs whose training and validation would pass it")

    @property
    def block_frames(self) -> int:
        return self.block_rollouts * self.n_steps * self.envs


class BudgetError(ValueError):
    """A budget that affords no block; the message is the one line to print."""


def validation_frames(cfg: PpoConfig) -> int:
    sets, _rank = plateau.VALIDATION_DESIGNS[cfg.validation]
    return cfg.validation_frames * sum(len(seeds) for _level, seeds in sets)


def affordable(cfg: PpoConfig, blocks: int) -> bool:
    """Whether the budget affords block ``blocks`` + 1 with its validation."""
    return (blocks + 1) * (cfg.block_frames + validation_frames(cfg)) <= cfg.budget_frames


def actor_module(model):
    """The SB3 policy's deterministic action as a torch module: observation -> mean action clipped to [-1, 1]
    (what ``model.predict(obs, deterministic=True)`` returns)."""
    import torch

    policy = model.policy

    class Actor(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.features, self.extractor, self.action_net = (policy.features_extractor, policy.mlp_extractor,
                                                              policy.action_net)

        def forward(self, obs):
            return torch.clamp(self.action_net(self.extractor.forward_actor(self.features(obs))), -1.0, 1.0)

    return Actor().eval()


def export(model, cfg: PpoConfig, out: Path, steps: int) -> None:
    """The deterministic actor as an ONNX rate policy (services/dqn/rate_policy.py) with its sha256."""
    import warnings

    import onnx
    import torch

    dim = rate_policy.observation_dim(cfg.history, len(FEATURES), cfg.kind)
    with warnings.catch_warnings():  # torch's note on its TorchScript exporter, which serves this graph
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(actor_module(model), (torch.zeros(1, dim),), str(out), input_names=[rate_policy.INPUT],
                          output_names=[rate_policy.OUTPUT], dynamic_axes={rate_policy.INPUT: {0: "batch"},
                                                                         rate_policy.OUTPUT: {0: "batch"}},
                          opset_version=17, dynamo=False)
    graph = onnx.load(str(out))
    info = {"format": rate_policy.FORMAT, "kind": cfg.kind, "bound": cfg.bound if cfg.kind == "residual" else 0.0,
            "observation_dim": dim, "steps": int(steps), "meta": policy_meta(ControllerConfig(history=cfg.history)),
            "learner": "stable-baselines3 PPO", "config": dataclasses.asdict(cfg)}
    del graph.metadata_props[:]
    entry = graph.metadata_props.add()
    entry.key, entry.value = "aquatrack", json.dumps(info)
    onnx.save(graph, str(out))
    write_checksum(out)


def make_model(cfg: PpoConfig, env):
    import torch
    from stable_baselines3 import PPO

    return PPO("MlpPolicy", env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
               n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
               ent_coef=cfg.ent_coef, seed=cfg.seed, device="cpu", verbose=0,
               policy_kwargs={"net_arch": {"pi": list(cfg.hidden_sizes), "vf": list(cfg.hidden_sizes)},
                              "activation_fn": torch.nn.Tanh})


def block_seed(cfg: PpoConfig, block: int) -> int:
    """The first scenario seed of a block's envs (env i runs this + i)."""
    return TRAIN_SEED_BASE * (cfg.seed + 1) + 1000 * block


def block_env(cfg: PpoConfig, block: int):
    return as_sb3(AquaTrackVectorEnv(cfg.envs, cfg.history, "continuous", levels=cfg.levels, kind=cfg.kind,
                                     bound=cfg.bound))


STOPPING = ("max_blocks", "patience", "budget_frames")
"""PpoConfig's fields that say when a run stops, not what its blocks compute: a run may go on under others."""


def training_settings(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in STOPPING}


def train(cfg: PpoConfig, out: Path) -> dict:
    """Runs the blocks not yet done under ``out``; returns the report (also OUT/train.json)."""
    import torch
    from stable_baselines3 import PPO

    if not affordable(cfg, 0):
        raise BudgetError(f"a budget of {cfg.budget_frames:,} frames leaves no block of {cfg.block_frames:,} "
                          f"training and {validation_frames(cfg):,} validation frames")
    torch.set_num_threads(1)
    out.mkdir(parents=True, exist_ok=True)
    report_path = out / "train.json"
    report = json.loads(report_path.read_text()) if report_path.is_file() else {}
    settings = training_settings(json.loads(json.dumps(dataclasses.asdict(cfg))))
    if report and training_settings(report["config"]) != settings:
        raise BudgetError(f"{out} holds a run of another configuration; give another --out")
    report["config"] = dataclasses.asdict(cfg)
    blocks = report.setdefault("blocks", [])
    rule = plateau.Plateau(cfg.patience)
    for b in blocks:
        rule.add(b["objective"])
    while not rule.stalled and affordable(cfg, len(blocks)) and not (cfg.max_blocks and len(blocks) >= cfg.max_blocks):
        k = len(blocks)
        env = block_env(cfg, k)
        if k == 0:
            model = make_model(cfg, env)
        else:
            previous = out / blocks[-1]["model"]
            verify_file(previous, "PPO model")
            model = PPO.load(previous, env=env, device="cpu")
        # SB3 seeds its generators and the env with the model's own seed when it makes or loads a model: the block's
        # generators and scenario seeds are set after it (model.set_random_seed seeds the env too, so the env last)
        model.set_random_seed(cfg.seed * 1000 + k)
        env.seed(block_seed(cfg, k))
        t0, cpu0 = time.perf_counter(), time.process_time()
        model.learn(total_timesteps=cfg.block_frames, reset_num_timesteps=(k == 0))
        wall = time.perf_counter() - t0
        name = f"block-{model.num_timesteps}"
        model.save(out / f"{name}.zip")
        write_checksum(out / f"{name}.zip")
        export(model, cfg, out / f"{name}.onnx", model.num_timesteps)
        score = plateau.validate(out / f"{name}.onnx", cfg.history, cfg.validation_frames, cfg.validation)
        blocks.append({"frames": int(model.num_timesteps), "wall_s": round(wall, 1),
                       "cpu_s": round(time.process_time() - cpu0, 1), "frames_per_s": round(cfg.block_frames / wall, 1),
                       "model": f"{name}.zip", "policy": f"{name}.onnx", **score,
                       "best": rule.add(score["objective"])})
        report_path.write_text(json.dumps(report, indent=1))  # each block's record survives an interruption
    best = blocks[rule.best]
    shutil.copyfile(out / best["policy"], out / "policy.onnx")
    write_checksum(out / "policy.onnx")
    report["stopped"] = ("patience" if rule.stalled else "blocks" if cfg.max_blocks and len(blocks) >= cfg.max_blocks
                         else "budget")
    report["best_policy"], report["best_objective"] = best["policy"], best["objective"]
    report["frames_simulated"] = blocks[-1]["frames"] + sum(b["validation_frames"] for b in blocks)
    report_path.write_text(json.dumps(report, indent=1))
    return report


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m research.ppo.train", description=__doc__.split("\n\n")[0],
                           formatter_class=HelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for the blocks' models, exports, train.json")
    add_config_args(parser, PpoConfig)
    ns = parser.parse_args(argv)
    cfg = config_from_args(PpoConfig, ns)
    refusal = unknown_levels(cfg.levels)
    if refusal:
        print(f"ppo.train: {refusal}", file=sys.stderr)
        return 2
    if cfg.kind == "residual" and not 0 < cfg.bound <= 1:
        print(f"ppo.train: --bound {cfg.bound}: a residual's bound is in (0, 1] of the rate limit", file=sys.stderr)
        return 2
    try:
        report = train(cfg, ns.out)
    except BudgetError as exc:
        print(f"ppo.train: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: report[k] for k in ("stopped", "best_policy", "best_objective", "frames_simulated")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "ppo.train"))
