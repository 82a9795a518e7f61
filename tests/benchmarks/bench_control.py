"""Benchmark: DQN act and learning step, and the mux decision, each beside a bare baseline measured in
the same run (the bare network forward; the bare forward + backward + Adam step on the same batch; the
mux's input bookkeeping alone).

    .venv/bin/python -m tests.benchmarks.bench_control

Targets: act <= 0.5 ms; one learning step (batch 50, H = 20) <= 3 ms; mux decision <= 100 us.
"""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from services.dqn.agent import DqnConfig
from services.dqn.core import ControllerConfig, DqnCore
from services.dqn.reward import RewardConfig
from services.mux.core import MuxConfig, MuxCore
from tests.helpers import tracks_msg
from tests.services.mux.test_core import feed as feed_inputs


def median_us(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e6)


def onnx_act_us(agent, state) -> float | None:
    """Act latency of the same network exported to ONNX and run by onnxruntime (None without it)."""
    try:
        from services.dqn.export import export
        from services.dqn.onnx_policy import OnnxPolicy
    except ImportError:
        return None
    folder = Path(tempfile.mkdtemp())
    agent.save(folder / "policy.pt", meta={})
    export(folder / "policy.pt", folder / "policy.onnx")
    policy = OnnxPolicy(folder / "policy.onnx")
    return median_us(lambda: policy.act(state, 0.1), 2000)


def main() -> int:
    torch.set_num_threads(1)
    core = DqnCore(ControllerConfig(history=20), DqnConfig(batch_size=50), RewardConfig())
    agent = core.agent
    rng = np.random.default_rng(0)
    for _ in range(2000):
        s = rng.normal(size=agent.state_dim).astype(np.float32)
        agent.memory.add(s, rng.integers(0, 9, 2), 1.0, s, False)
    state = rng.normal(size=agent.state_dim).astype(np.float32)
    act = median_us(lambda: agent.act(state, 0.1), 2000)
    x = torch.as_tensor(state).unsqueeze(0)

    def bare_forward():
        with torch.no_grad():
            agent.q_current(x)

    forward = median_us(bare_forward, 2000)
    learn = median_us(agent.learn_step, 500)
    batch = agent.memory.sample(50)
    opt = torch.optim.Adam(agent.q_current.parameters(), lr=1e-5)

    def bare_update():
        q = agent.q_current(batch[0])
        loss = sum(F.smooth_l1_loss(h.gather(1, batch[1][:, d:d + 1]).squeeze(1), batch[2]) for d, h in enumerate(q))
        opt.zero_grad()
        loss.backward()
        opt.step()

    bare = median_us(bare_update, 500)
    step_seq = iter(range(10**9))
    mux = MuxCore(MuxConfig())

    def inputs():
        """The bookkeeping alone: this frame's controller messages submitted, its tracks built."""
        k = next(step_seq)
        feed_inputs(mux, k)
        return tracks_msg(k, xc=0.3)

    decide_us = median_us(lambda: mux.decide(inputs()), 5000) - median_us(inputs, 5000)
    onnx_act = onnx_act_us(agent, state)
    print(f"DQN act (H=20, 2 heads x 9):      {act:8.1f} us   bare forward {forward:7.1f} us   ratio {act / forward:.2f}"
          f"   (target <= 500 us)")
    print(f"DQN learning step (batch 50):     {learn:8.1f} us   bare fwd+bwd {bare:7.1f} us   ratio {learn / bare:.2f}"
          f"   (target <= 3000 us)")
    print(f"mux decision (inputs excluded):   {decide_us:8.1f} us   (target <= 100 us)")
    if onnx_act is not None:
        print(f"DQN act from ONNX (onnxruntime):  {onnx_act:8.1f} us   torch act {act:7.1f} us   ratio {onnx_act / act:.2f}")
    print(json.dumps({"act_us": act, "bare_forward_us": forward, "learn_us": learn, "bare_update_us": bare,
                      "mux_decide_us": decide_us, "onnx_act_us": onnx_act}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
