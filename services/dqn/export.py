"""Export a DQN policy to ONNX, for a robot computer without torch.

    .venv/bin/python -m services.dqn.export --policy services/dqn/policies/dqn_h20.pt --out dqn_h20.onnx

The network (shared trunk, one Q head per action dimension) is exported with torch.onnx: input
``state`` [batch, state_dim], outputs ``q_yaw`` and ``q_pitch`` [batch, levels]; the checkpoint's meta
(history, levels, scales), steps and updates go into the model's metadata, so the ONNX policy refuses a
controller configured differently, as the checkpoint does. A sha256 sidecar is written beside it. The
DQN service acts from it with ``--onnx FILE`` (services.dqn.onnx_policy, onnxruntime, no torch).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from services.dqn.agent import DoubleDqnAgent, QNetwork
from services.dqn.config import network_of
from services.dqn.onnx_policy import FORMAT, INPUT, OUTPUTS
from services.runtime.cli import OneLineParser, run_tool
from services.runtime.modelfile import ModelFileError, write_checksum

OPSET = 17
"""ONNX opset of the export (onnxruntime >= 1.14 runs it)."""


def export(policy: Path, out: Path) -> dict:
    payload = DoubleDqnAgent.read_checkpoint(policy)
    shape = network_of(payload)
    net = QNetwork(payload["state_dim"], tuple(payload["n_actions"]), shape["hidden_sizes"], shape["dueling"])
    net.load_state_dict(payload["q_current"])
    net.eval()
    if len(payload["n_actions"]) != len(OUTPUTS):
        raise ModelFileError(f"{policy}: {len(payload['n_actions'])} heads, the ONNX policy has {len(OUTPUTS)}")
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.onnx.export(net, (torch.zeros(1, payload["state_dim"]),), str(out), input_names=[INPUT],
                      output_names=list(OUTPUTS), dynamic_axes={INPUT: {0: "batch"}, **{o: {0: "batch"} for o in OUTPUTS}},
                      opset_version=OPSET, dynamo=False)
    import onnx

    model = onnx.load(str(out))
    info = {"format": FORMAT, "meta": payload["meta"], "state_dim": payload["state_dim"],
            "n_actions": payload["n_actions"], "steps": int(payload["steps"]), "updates": int(payload["updates"]),
            "source": str(policy)}
    del model.metadata_props[:]
    entry = model.metadata_props.add()
    entry.key, entry.value = "aquatrack", json.dumps(info)
    onnx.save(model, str(out))
    write_checksum(out)
    return info


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m services.dqn.export", description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", type=Path, required=True, help="DQN checkpoint (.pt)")
    p.add_argument("--out", type=Path, required=True, help="ONNX file to write")
    ns = p.parse_args(argv)
    try:
        info = export(ns.policy, ns.out)
    except ModelFileError as exc:
        print(f"export: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": str(ns.out), **{k: info[k] for k in ("state_dim", "n_actions", "steps", "meta")}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "export"))
