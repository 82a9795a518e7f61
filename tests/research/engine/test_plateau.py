"""Training to plateau (PLAN.md section 8): the validation objective's order, the patience rule, and a small
stage 3 in blocks whose best checkpoint becomes the policy."""
from __future__ import annotations

import pytest

from research.dqn import plateau_screen
from research.dqn.vector_train import TrainerConfig, train
from research.engine import plateau


def record(e250: int, e100: int, e20: int, yaw: float, pitch: float) -> dict:
    return {"loss_events": {"250": {"events": e250}, "100": {"events": e100}, "20": {"events": e20}},
            "immediate_reward_yaw": yaw, "immediate_reward_pitch": pitch}


def test_the_objective_sums_events_longest_threshold_first_and_then_the_mean_reward():
    records = [record(1, 2, 5, 0.6, 0.4), record(0, 1, 3, 0.2, 0.0)]
    assert plateau.objective(records) == pytest.approx((1, 3, 8, -0.3))  # -((0.6 + 0.4) / 2 + (0.2 + 0) / 2) / 2
    # one 250-frame loss outweighs any number of shorter ones and any reward
    fewer_long = plateau.objective([record(0, 9, 30, 0.1, 0.1)])
    assert fewer_long < plateau.objective([record(1, 1, 1, 0.9, 0.9)])


@pytest.mark.parametrize("objectives, best, stalled_after", [
    ([(3, 0, 0, 0.0), (2, 0, 0, 0.0), (2, 0, 0, 0.0), (2, 1, 0, 0.0)], 1, 4),  # a tie is no improvement
    ([(1, 0, 0, -0.5), (1, 0, 0, -0.6), (1, 0, 0, -0.55), (0, 5, 5, 0.0), (0, 5, 5, 0.1)], 3, None),
    ([(0, 0, 0, -0.1), (0, 0, 1, -0.9), (0, 0, 0, -0.2), (0, 0, 0, -0.3)], 3, None),
])
def test_the_patience_rule_keeps_the_first_best_and_stops_after_two_without_improvement(objectives, best, stalled_after):
    rule, stalled_at = plateau.Plateau(patience=2), None
    for k, value in enumerate(objectives, 1):
        rule.add(value)
        if rule.stalled and stalled_at is None:
            stalled_at = k
    assert rule.best == best and stalled_at == stalled_after


def test_stage3_to_plateau_keeps_every_block_and_ships_the_best_checkpoint(tmp_path):
    cfg = TrainerConfig(history=5, envs=2, batch_size=32, train_every=2, stage1_frames=200, pretrain_steps=20,
                        stage2_frames=400, stage3_frames=1200, stage3_block_frames=400, patience=1,
                        plateau_validation_frames=300)
    stage3 = train(cfg, tmp_path)["stage3"]
    blocks = stage3["blocks"]
    assert [b["frames"] for b in blocks] == [400, 800, 1200][:len(blocks)]
    assert all((tmp_path / b["checkpoint"]).is_file() for b in blocks)
    best = min(range(len(blocks)), key=lambda i: tuple(blocks[i]["objective"]))  # first of equal minima
    assert stage3["best_checkpoint"] == blocks[best]["checkpoint"] and [b["best"] for b in blocks][best]
    assert (tmp_path / "stage3.pt").read_bytes() == (tmp_path / blocks[best]["checkpoint"]).read_bytes()
    if stage3["stopped"] == "patience":
        assert len(blocks) - 1 - best >= 1 and stage3["frames"] < 1200
    else:
        assert stage3["frames"] == 1200
    assert stage3["validation_frames"] == len(blocks) * 10 * 300
    # the score is the shipped policy's: validating stage3.pt again gives the best block's objective
    again = plateau.validate(tmp_path / "stage3.pt", 5, 300)
    assert again["objective"] == pytest.approx(blocks[best]["objective"])
    assert set(again["per_level"]) == {"L0", "L6"}


def test_the_screen_chooses_the_configuration_whose_worse_seed_is_best():
    def run(gamma, replay, seed, objective):
        return {"gamma": gamma, "replay_size": replay, "seed": seed, "best_objective": objective}
    runs = [run(0.95, 2000, 0, [0, 1, 4, -0.5]), run(0.95, 2000, 1, [2, 0, 0, -0.6]),   # worse seed: 2 long losses
            run(0.99, 2000, 0, [1, 1, 1, -0.4]), run(0.99, 2000, 1, [1, 0, 9, -0.3]),   # worse: (1, 1, 1, -0.4)
            run(0.99, 50000, 0, [0, 0, 0, -0.7]), run(0.99, 50000, 1, [1, 2, 0, -0.7])]  # worse: (1, 2, 0, -0.7)
    choice = plateau_screen.choose(runs)
    assert choice["worse_seed_objective"] == {"g0.95-r2000": [2, 0, 0, -0.6], "g0.99-r2000": [1, 1, 1, -0.4],
                                              "g0.99-r50000": [1, 2, 0, -0.7]}
    assert choice["chosen"] == "g0.99-r2000"  # its best seed is worse than 50000's, its worse seed better
