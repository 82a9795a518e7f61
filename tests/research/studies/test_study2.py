"""Study 2 as an experiment (research/studies/study2.py): the adaptation curve and its t interval by hand, and
the quick mode end to end: independent chains that learn, the frozen control at t = 0, the same held-out seeds
for every snapshot and reference, the changed robot everywhere."""
from __future__ import annotations

import json

import numpy as np
import pytest

from research.studies import study2
from research.studies.model_changes import MODEL_CHANGES, changed_world
from research.studies.statistics import t_interval
from sim.core import WorldParams


def test_t_interval_by_hand():
    """(1, 2, 3, 4): mean 2.5, s = sqrt(5/3), t(0.975; 3) = 3.182446305284263."""
    mean, low, high = t_interval([1.0, 2.0, 3.0, 4.0])
    half = 3.182446305284263 * np.sqrt(5 / 3) / 2
    assert mean == 2.5 and (low, high) == pytest.approx((2.5 - half, 2.5 + half), rel=1e-12)
    assert t_interval([0.3, 0.3]) == (0.3, 0.3, 0.3)  # no spread, no interval


def test_adaptation_curve_and_how_fast():
    chains = [[0.5, 0.6, 0.7], [0.5, 0.62, 0.71], [0.5, 0.45, 0.69]]
    curve = study2.adaptation(chains, frozen=0.5)
    assert [c["t"] for c in curve] == [0, 1, 2] and curve[0]["difference"] == 0.0
    assert curve[2]["difference"] == pytest.approx(0.2)
    assert curve[1]["ci95"][0] < 0 < curve[2]["ci95"][0]  # t = 1 straddles 0, t = 2 lies above it
    assert study2.how_fast(curve) == 2
    assert study2.how_fast(study2.adaptation([[0.5, 0.4], [0.5, 0.45]], 0.5)) is None


def test_model_changes_reach_the_swimmer():
    damped = changed_world(WorldParams(), "damping_x3_negative_buoyancy").swimmer
    assert damped.angular_damping_scale == 3.0 and damped.buoyancy_coef == 0.97
    failed = changed_world(WorldParams(), "right_rear_flipper_failed").swimmer
    assert failed.flipper_faulty == (False, False, False, False, False, True)
    assert changed_world(WorldParams(), None) == WorldParams()
    with pytest.raises(ValueError, match="valid: " + ", ".join(MODEL_CHANGES)):
        changed_world(WorldParams(), "left_wing_missing")


def test_quick_mode_end_to_end(tmp_path):
    assert study2.main(["--quick", "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "study2.json").read_text())
    cfg = study2.QUICK
    assert set(data["results"]) == set(MODEL_CHANGES)
    for change, r in data["results"].items():
        assert len(r["chains"]) == cfg.chains and all(len(c) == cfg.trials for c in r["chains"])
        # the chains share scenario seeds and differ in their learning seed
        assert [[t["seed"] for t in c] for c in r["chains"]] == [[study2.CHAIN_SEED0 + t for t in range(cfg.trials)]] * 2
        assert [c[0]["chain"] for c in r["chains"]] == list(range(cfg.chains))
        assert all(t["frames"] == cfg.trial_frames and t["updates"] > 0 for c in r["chains"] for t in c)
        assert r["adaptation"][0]["difference"] == 0.0 and len(r["adaptation"]) == cfg.trials + 1
        held = json.loads((tmp_path / change / "held_out.json").read_text())
        seeds = [study2.HELD_OUT_SEED0 + j for j in range(cfg.held_out_trials)]
        for records in [held["frozen"], held["pid_tuned"], held["pid_retuned"], *[s for c in held["snapshots"] for s in c]]:
            assert [x["seed"] for x in records] == seeds and all(x["frames"] == cfg.held_out_frames for x in records)
        # the chain's policies learned: two chains from one start end apart (their learning seeds differ)
        a, b = (tmp_path / change / f"chain{c}" / f"trial{cfg.trials - 1}" / "policy.pt" for c in range(2))
        assert a.read_bytes() != b.read_bytes()
        assert (tmp_path / change / "pid_retune" / "report.md").is_file()
    report = (tmp_path / "report.md").read_text()
    assert "frozen DQN (control)" in report and "re-tuned PID" in report and "Adaptation" in report
    # a second run reuses every trial on disk and writes the same figures
    before = (tmp_path / "study2.json").read_text()
    assert study2.main(["--quick", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "study2.json").read_text())["results"] == json.loads(before)["results"]
