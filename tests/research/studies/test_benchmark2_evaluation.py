"""Benchmark 2's evaluation (research/studies/benchmark2_evaluation.py): the decision rule and the family's
statistics by hand on made-up trials, the arms it reads, the plan's rule on the best arm, and a quick run."""
from __future__ import annotations

import json

import pytest

from research.studies import benchmark2
from research.studies import benchmark2_evaluation as ev
from services.runtime.provenance import write_json_gz

HOUR = 90_000  # frames


def record(arm_seed: int, control: int, other: int = 0, hours: float = 1.0) -> dict:
    return {"arm_seed": arm_seed, "loss_events": {"250": {"events": control + other, "exposure_frames": hours * HOUR}},
            "loss_causes": {"250": {"control": control, "perception": other}}}


def test_the_decision_rule_by_hand():
    assert ev.decision(0.4, (0.2, 0.8)).startswith("win")
    assert ev.decision(0.7, (0.5, 0.9)).startswith("better than the PID, not the goal")
    assert ev.decision(1.5, (1.2, 2.0)) == "worse than the PID: a ratio below 1.20 is excluded"
    assert ev.decision(0.9, (0.6, 1.3)) == "not shown either way: a ratio below 0.60 is excluded"
    assert ev.decision(float("nan"), (float("nan"), float("nan"))).startswith("no decision")


def test_the_family_statistics_by_hand():
    """PID: seeds 1-3 at 8, 10 and 9 control-caused events in 1 h each (and 2 perception-caused in each);
    dqn-paper: seeds 10-12 at 20, 24 and 22: per-seed rates, their means, the ratio 22 / 9, Holm with the three
    learned arms not run counted at p = 1."""
    pid = [record(1, 8, 2), record(2, 10, 2), record(3, 9, 2)]
    dqn = [record(10, 20), record(11, 24), record(12, 22)]
    s = ev.level_statistics({"pid": pid, "dqn-paper": dqn}, {"pid": pid, "dqn-paper": dqn}, qualifying=True)
    assert s["arms"]["pid"]["control"]["seed_rates"] == [8.0, 10.0, 9.0]
    assert s["arms"]["pid"]["all"]["mean_of_seed_rates"] == pytest.approx(11.0)
    c = s["comparisons"]["dqn-paper"]
    assert c["ratio"] == pytest.approx(22 / 9)
    assert c["p_holm"] == pytest.approx(min(1.0, 4 * c["p"]))  # the smallest of m = 4, the others at 1
    assert c["confidence"] == pytest.approx(1 - 0.05 / 4) and c["ci"][0] > 1
    assert c["decision"].startswith("worse than the PID")
    assert ev.level_statistics({"pid": pid, "dqn-paper": dqn}, {}, qualifying=False)["comparisons"] == {}


def test_the_best_arm_must_be_the_validations(tmp_path, capsys):
    folder = tmp_path / "a"
    folder.mkdir()
    (folder / "arm.json").write_text(json.dumps({"runs": []}))
    arms = {"dqn-paper": ev.Arm("dqn-paper", [10, 11], [[5, 0, 0, 0], [7, 0, 0, 0]]),
            "ppo": ev.Arm("ppo", [10, 11], [[3, 0, 0, 0], [8, 0, 0, 0]]), "pid": ev.Arm("pid", [1], [[0, 0, 0, 0]])}
    assert ev.best_on_validation(arms) == "ppo"  # mean 5.5 against dqn-paper's 6; the PID is not a learned arm
    assert ev.main(["--arm", "pid=" + str(tmp_path / "nothing"), "--best", "ppo", "--out", str(tmp_path / "o")]) == 2
    assert "neither an arm.json" in capsys.readouterr().err


def test_a_quick_evaluation_of_a_pid_arm_and_a_rate_arm(tmp_path, capsys):
    pid = tmp_path / "pid"
    for s, kp in ((41001, 0.9), (41002, 0.7)):
        (pid / f"seed{s}").mkdir(parents=True)
        best = {"gains": {"yaw_kp": kp, "yaw_ki": 0.0, "yaw_kd": 0.2, "pitch_kp": 0.5, "pitch_ki": 0.0, "pitch_kd": 0.1},
                "validation": {"objective": [1, 2, 3, -0.5]}}
        write_json_gz(pid / f"seed{s}" / "search.json.gz", {"best": best})
    ppo = tmp_path / "ppo"
    assert benchmark2.main(["ppo", "--quick", "--seeds", "10", "11", "--out", str(ppo)]) == 0
    out = tmp_path / "eval"
    args = ["--quick", "--arm", f"pid={pid}", "--arm", f"ppo={ppo}", "--out", str(out)]
    assert ev.main([*args, "--best", "dqn-paper"]) == 2
    assert "the validation ranks ppo first" in capsys.readouterr().err
    assert ev.main([*args, "--best", "ppo"]) == 0
    results = json.loads((out / "evaluation.json").read_text())
    assert list(results["levels"]) == ["L0", "C5+2"] and "ppo" in results["levels"]["C5+2"]["comparisons"]
    trials = json.loads((out / "C5+2" / "ppo.json").read_text())["trials"]
    assert [t["arm_seed"] for t in trials] == [10, 11, 10, 11] and [t["seed"] for t in trials] == [40500, 40501, 40502, 40503]
    selected = json.loads((out / "C5+2" / "pid-selected.json").read_text())["trials"]
    assert {t["arm_seed"] for t in selected} == {41001}  # tied objectives: the lower search seed
    assert "**ppo**" in (out / "report.md").read_text()
