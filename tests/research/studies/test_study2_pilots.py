"""Study 2's pilots (research/studies/study2_pilots.py): the ladder's rule and the starting policy's choice by hand,
the ladders reaching the swimmer, and both pilots' quick modes (the replay carried from trial to trial)."""
from __future__ import annotations

import json

import pytest
import torch

from research.engine.model_changes import KNOWN_CHANGES, LADDERS, NOMINAL, changed_world
from research.studies import study2_pilots as pilots
from sim.core import WorldParams


def figures(reward: float, events: int, hours: float = 1.0) -> dict:
    return {"reward": reward, "loss_250": {"events": events, "per_hour": events / hours, "hours": hours}}


def test_the_ladders_rule_by_hand():
    nominal = figures(0.60, 3)
    assert pilots.qualifies(figures(0.59, 6), nominal)["by_loss"]          # 6 >= 2 x 3
    assert not pilots.qualifies(figures(0.59, 5), nominal)["qualifies"]    # 5 < 6, reward 0.01 below
    assert pilots.qualifies(figures(0.50, 0), nominal) == {"by_loss": False, "by_reward": True, "qualifies": True}
    none = figures(0.60, 0)  # no nominal event: counted from one, so a rung needs 2 in the same hours
    assert not pilots.qualifies(figures(0.60, 1), none)["qualifies"] and pilots.qualifies(figures(0.60, 2), none)["by_loss"]


def test_the_ladders_reach_the_swimmer():
    assert [name for name, _o, _w in LADDERS["damping"]] == ["damping_x2", "damping_x3", "damping_x4", "damping_x6"]
    assert changed_world(WorldParams(), "damping_x6").swimmer.angular_damping_scale == 6.0
    assert changed_world(WorldParams(), "buoyancy_0.93").swimmer.buoyancy_coef == 0.93
    both = changed_world(WorldParams(), "flipper_both_rear").swimmer.flipper_faulty
    assert both == (False, False, True, False, False, True)
    assert changed_world(WorldParams(), NOMINAL) == WorldParams() and KNOWN_CHANGES[NOMINAL] == {}


def test_the_starting_policy_is_the_median_seed(tmp_path):
    runs = [{"seed": s, "out": str(tmp_path / f"seed{s}"), "best_objective": [o, 0, 0, 0.0]}
            for s, o in ((10, 5), (11, 3), (12, 9), (13, 3))]
    (tmp_path / "arm.json").write_text(json.dumps({"runs": runs}))
    policy, seed = pilots.median_seed_policy(tmp_path)  # ordered 11 (3), 13 (3), 10 (5), 12 (9): the lower median
    assert (seed, policy) == (13, tmp_path / "seed13" / "stage3.pt")


def test_the_quick_ladder_pilot_names_each_ladders_condition(tmp_path):
    assert pilots.main(["ladder", "--quick", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "pilot.json").read_text())
    assert list(result["ladders"]) == list(LADDERS)
    for change, lad in result["ladders"].items():
        first = next((r["rung"] for r in lad["rungs"] if r["qualifies"]), None)
        assert lad["condition"] == first and len(lad["rungs"]) == len(LADDERS[change])
    assert "Each ladder's condition" in (tmp_path / "report.md").read_text()


def test_the_quick_learning_rate_pilot_carries_the_replay(tmp_path, capsys):
    assert pilots.main(["learning-rate", "--quick", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "pilot.json").read_text())
    assert set(result["rates"]) == {"1e-05", "0.0001"} and result["learning_rate"] in pilots.LEARNING_RATES
    sizes = [len(torch.load(tmp_path / "lr1e-05" / "chain0" / f"trial{t}" / "policy.pt", weights_only=True)
                 ["replay"]["rewards"]) for t in range(pilots.PILOT_TRIALS)]
    assert 0 < sizes[0] < sizes[1] < sizes[2]  # each trial's replay holds the last one's and its own
    assert pilots.main(["ladder"]) == 2
    assert "give --start-arm" in capsys.readouterr().err


@pytest.mark.parametrize("name", sorted(KNOWN_CHANGES))
def test_every_known_change_has_launcher_flags(name):
    from research.engine.model_changes import launcher_flags

    flags = launcher_flags(name)
    assert (flags == []) == (name == NOMINAL)
