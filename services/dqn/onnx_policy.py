"""A DQN policy exported to ONNX (services.dqn.export), acting through onnxruntime without torch:
the agent the DQN service's ``--onnx`` mode hands to DqnCore on the robot. It acts as the trained
agent does (greedy per head, epsilon draws state by state) and never learns."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from services.dqn.acting import epsilon_greedy
from services.runtime.modelfile import ModelFileError, verify_file

FORMAT = "aquatrack-dqn-onnx-v1"
INPUT = "state"
OUTPUTS = ("q_yaw", "q_pitch")


def open_model(path: Path | str, fmt: str | tuple[str, ...], exporter: str, expected_meta: dict | None = None):
    """(onnxruntime session, the model's aquatrack metadata) of an exported policy file: its sha256 sidecar
    checked, its format ``fmt`` (or one of them) and its meta against ``expected_meta``; ModelFileError (one
    line) otherwise."""
    path = Path(path)
    verify_file(path, "ONNX policy")
    try:
        import onnxruntime
    except ImportError:
        raise ModelFileError(f"{path}: the ONNX policy needs onnxruntime (pip install onnxruntime)") from None
    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1  # one frame's state: threads only cost
    try:
        session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own Fail/InvalidGraph types
        raise ModelFileError(f"{path}: not a readable ONNX model ({type(exc).__name__}: "
                             f"{(str(exc).strip().splitlines() or [''])[0][:200]})") from None
    info = model_info(session)
    formats = (fmt,) if isinstance(fmt, str) else fmt
    if info.get("format") not in formats:
        raise ModelFileError(f"{path}: not an {' or '.join(formats)} model (export it with {exporter})")
    for key, value in (expected_meta or {}).items():
        if info["meta"].get(key) != value:
            raise ModelFileError(f"{path}: {key} is {info['meta'].get(key)!r}, expected {value!r}")
    return session, info


def model_info(session) -> dict:
    """The aquatrack metadata of an onnxruntime session's model ({} when it has none)."""
    raw = session.get_modelmeta().custom_metadata_map.get("aquatrack")
    try:
        return json.loads(raw) if raw else {}
    except ValueError:
        return {}


class OnnxPolicy:
    def __init__(self, path: Path | str, expected_meta: dict | None = None, seed: int = 0):
        path = Path(path)
        self.session, info = open_model(path, FORMAT, "python -m services.dqn.export", expected_meta)
        self.path, self.meta = path, info["meta"]
        self.state_dim, self.n_actions = int(info["state_dim"]), tuple(info["n_actions"])
        self.steps, self.updates = int(info["steps"]), int(info["updates"])
        self.last_loss = float("nan")
        self.rng = np.random.default_rng(seed + 1)  # the trained agent's exploration stream for this seed

    def epsilon(self) -> float:
        return 0.0  # a fixed policy: no schedule of its own

    def q_values(self, states: np.ndarray) -> list[np.ndarray]:
        return self.session.run(list(OUTPUTS), {INPUT: np.asarray(states, np.float32).reshape(-1, self.state_dim)})

    def act(self, state: np.ndarray, epsilon: float) -> tuple[np.ndarray, list[np.ndarray]]:
        actions, qs = self.act_batch(state[np.newaxis], epsilon)
        return actions[0], [q[0] for q in qs]

    def act_batch(self, states: np.ndarray, epsilon: float) -> tuple[np.ndarray, list[np.ndarray]]:
        qs = self.q_values(states)
        return epsilon_greedy(qs, self.n_actions, epsilon, self.rng), qs

    def store(self, *_transition, **_env) -> None:
        raise RuntimeError("an ONNX policy does not learn: run the DQN service with --training false")

    def learn_if_due(self) -> int:
        return 0
