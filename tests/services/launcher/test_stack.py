"""The report's exploration line follows the DQN's epsilon schedule from the loaded policy's step count."""
import torch

from services.dqn.config import shipped_policy
from services.launcher.stack import exploration_label, policy_steps

SCHEDULE = {"epsilon_start": 0.2, "epsilon_end": 0.02, "epsilon_decay_steps": 20000}


def test_exploration_label_by_hand():
    assert exploration_label(SCHEDULE, 0) == "epsilon 0.2 -> 0.02 over the next 20000 steps"
    # 5,000 of 20,000 steps: 0.2 + 0.25 (0.02 - 0.2) = 0.155
    assert exploration_label(SCHEDULE, 5000).startswith("epsilon 0.155 -> 0.02 over the next 15000 steps")
    assert exploration_label(SCHEDULE, 20000).startswith("epsilon 0.02 throughout")


def test_policy_steps_is_what_the_checkpoint_holds(tmp_path):
    policy = shipped_policy(20)
    assert policy_steps(policy) == torch.load(policy, map_location="cpu", weights_only=True)["steps"] > 20000
    assert policy_steps(None) == 0 and policy_steps(tmp_path / "x.onnx") == 0


def test_summary_paths_inside_the_checkout_are_written_relative():
    """The run's summary keeps each service's resolved config; a default such as the CNN's weights is an absolute
    path in this checkout, which a committed summary must not hold (tests/research/test_results_files.py)."""
    from services.detector.cnn import DEFAULT_WEIGHTS
    from services.launcher.run import CHECKOUT, checkout_relative

    resolved = {"detector": {"weights": str(DEFAULT_WEIGHTS), "threshold": 0.5, "lcm_url": None},
                "sim": {"extra": [str(CHECKOUT / "sim" / "x.json"), "/elsewhere/file", "plain"]}}
    out = checkout_relative(resolved)
    assert out["detector"] == {"weights": "services/detector/weights/diver_cnn.pt", "threshold": 0.5, "lcm_url": None}
    assert out["sim"]["extra"] == ["sim/x.json", "/elsewhere/file", "plain"]
    assert (CHECKOUT / out["detector"]["weights"]).resolve() == DEFAULT_WEIGHTS.resolve()
