"""benchmark2 pilot's quick mode end to end: every 250-frame event has one cause, the rates are the events over
the exposure, the report names each level and a level's qualification follows the plan's rule; bad gains are
one line and status 2."""
from __future__ import annotations

import json

import pytest

from research import loss_events as le
from research.studies import benchmark2


def test_the_quick_pilot_reports_every_level_with_its_causes(tmp_path):
    assert benchmark2.main(["pilot", "--quick", "--out", str(tmp_path)]) == 0
    saved = json.loads((tmp_path / "pilot.json").read_text())
    assert list(saved["figures"]) == ["L0", "C5"]
    for level, f in saved["figures"].items():
        records = saved["trials"][level]
        assert f["events"] == sum(r["loss_events"]["250"]["events"] for r in records)
        assert f["control"] + f["perception"] == f["events"]
        hours = sum(r["loss_events"]["250"]["exposure_frames"] for r in records) / le.FRAMES_PER_HOUR
        assert f["control_rate"] == pytest.approx(f["control"] / hours) and f["rate"] == pytest.approx(f["events"] / hours)
        assert f["qualifies"] == (f["control"] / hours >= 6.0)
    report = (tmp_path / "report.md").read_text()
    assert "| L0 | nominal |" in report and "| C5 | C1 + C2 + C3 |" in report
    # a second run with the same key reuses the trials (resumable)
    before = (tmp_path / "pilot.json").read_text()
    assert benchmark2.main(["pilot", "--quick", "--out", str(tmp_path)]) == 0
    assert json.loads((tmp_path / "pilot.json").read_text())["trials"] == json.loads(before)["trials"]


def test_unreadable_gains_are_one_line_and_status_2(tmp_path, capsys):
    bad = tmp_path / "gains.json"
    bad.write_text("{not json")
    assert benchmark2.main(["pilot", "--quick", "--pid-gains", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("benchmark2: cannot read PID gains")
    bad.write_text(json.dumps({"yaw_gain": 1.0}))
    assert benchmark2.main(["pilot", "--quick", "--pid-gains", str(bad), "--out", str(tmp_path)]) == 2


def test_the_raising_rule_steps_every_sized_factor_to_its_bound():
    from research.engine.levels import CONTROL_LEVELS, RAISE_STEPS, control_levels, level_world

    assert control_levels(0) == CONTROL_LEVELS
    one, two = control_levels(1), control_levels(RAISE_STEPS)
    assert sorted(one) == ["C1+1", "C2+1", "C4+1", "C5+1"]  # the failed flipper has no size
    assert one["C1+1"]["diver"]["forward_speed_m_s"] == (0.7, 1.0) and one["C1+1"]["diver"]["turn_rate_max_rad_s"] == 0.45
    assert two["C1+2"]["diver"]["forward_speed_m_s"] == (0.8, 1.0) and two["C1+2"]["diver"]["turn_rate_max_rad_s"] == 0.5
    assert (one["C2+1"]["swimmer"]["transport_delay_s"], two["C2+2"]["swimmer"]["transport_delay_s"]) == (0.8, 0.9)
    assert (one["C4+1"]["swimmer"]["autopilot_tau_s"], two["C4+2"]["swimmer"]["autopilot_tau_s"]) == (0.4, 0.5)
    assert control_levels(3)["C2+3"]["swimmer"]["transport_delay_s"] == 0.9  # at its bound: nothing left to raise
    c5 = level_world("C5+2")
    assert c5.swimmer.transport_delay_s == 0.9 and c5.swimmer.flipper_faulty[5] and c5.diver.turn_rate_max_rad_s == 0.5


def test_the_quick_screen_trains_each_configuration_as_it_says(tmp_path):
    """best-shot-screen --quick with the reference and the expert configuration: each ran its own settings (the
    expert's 3-step returns, gamma, replay, teacher and averaged checkpoints), no choice before all have run."""
    import torch

    out = tmp_path / "screen"
    assert benchmark2.main(["best-shot-screen", "--quick", "--configs", "paper", "expert", "--out", str(out)]) == 0
    screen = json.loads((out / "screen.json").read_text())
    assert [r["config"] for r in screen["rows"]] == ["paper", "expert"] and screen["choice"] is None
    paper, expert = (json.loads((out / name / "train.json").read_text()) for name in ("paper", "expert"))
    assert (paper["dqn"]["n_step"], paper["dqn"]["gamma"], paper["dqn"]["replay_size"]) == (1, 0.95, 2000)
    assert (expert["dqn"]["n_step"], expert["dqn"]["gamma"], expert["dqn"]["replay_size"], expert["dqn"]["dueling"]) == \
        (3, 0.98, 100_000, True)
    assert (paper["config"]["teacher"], expert["config"]["teacher"]) == ("pre-search", "installed")
    meta = {name: torch.load(out / name / "stage3.pt", weights_only=True)["meta"] for name in ("paper", "expert")}
    assert "acting_net" not in meta["paper"] and meta["expert"]["acting_net"] == "polyak average, window 50000"
    report = (out / "report.md").read_text()
    assert "| expert | teacher installed, gamma 0.98, n_step 3" in report and "**No choice**" in report


def test_the_screen_chooses_the_lowest_objective_but_the_reference_ties_to_the_earlier():
    rows = [{"config": "paper", "best_objective": [1, 0, 0, -0.9]},
            {"config": "expert-utd0.25", "best_objective": [3, 4, 5, -0.5]},
            {"config": "expert-gamma0.99", "best_objective": [3, 4, 5, -0.5]},
            {"config": "expert", "best_objective": [3, 4, 6, -0.7]}]
    assert benchmark2.screen_choice(rows) == "expert-gamma0.99"  # tied with utd0.25, earlier in SCREEN
    assert set(benchmark2.SCREEN) >= {r["config"] for r in rows} and len(benchmark2.SCREEN) <= 8


def test_the_best_shot_arm_is_the_screens_choice_on_what_the_screen_left_of_b(capsys):
    """Arm 3: the chosen configuration's changes on arm 2's procedure, (B - 8 x 1 M) / 10 = 7.2 M frames a seed
    (PLAN.md's dated section); with no choice yet, best-shot is a one-line refusal; once BEST_SHOT is written, it
    is the committed screen's choice."""
    from tests.conftest import ROOT

    arm = benchmark2.best_shot_arm("expert-gamma0.99")
    assert (arm.gamma, arm.n_step, arm.dueling, arm.teacher) == (0.99, 3, True, "installed")
    assert arm.budget_frames == 7_200_000 and arm.stage3_block_frames == 1_000_000
    assert (arm.patience, arm.validation, arm.history) == (3, "benchmark2", 20)
    with pytest.raises(ValueError, match="but the reference"):
        benchmark2.best_shot_arm("paper")
    screen = ROOT / "results" / "benchmark2" / "best-shot-screen" / "screen.json"
    if benchmark2.BEST_SHOT is None:
        assert benchmark2.main(["best-shot"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "BEST_SHOT" in err[0]
        assert not screen.is_file() or json.loads(screen.read_text())["choice"] is None, \
            "the screen has chosen: write its choice into benchmark2.BEST_SHOT"
    else:
        assert json.loads(screen.read_text())["choice"] == benchmark2.BEST_SHOT


def test_the_quick_rate_arms_train_each_seed_and_report_it(tmp_path):
    """benchmark2 ppo / residual --quick with one seed: the arm's report row, its policy an exported rate policy
    of the arm's kind."""
    from services.dqn.rate_policy import OnnxRatePolicy

    for arm, kind in (("ppo", "direct"), ("residual", "residual")):
        out = tmp_path / arm
        assert benchmark2.main([arm, "--quick", "--seeds", "10", "--out", str(out)]) == 0
        runs = json.loads((out / "arm.json").read_text())["runs"]
        assert [r["seed"] for r in runs] == [10] and runs[0]["stopped"] == "budget"
        assert OnnxRatePolicy(out / "seed10" / "policy.onnx").kind == kind
        assert "| 10 | budget | block-" in (out / "report.md").read_text()
    assert benchmark2.main(["ppo", "--quick", "--seeds", "11", "--out", str(tmp_path / "ppo")]) == 0
    runs = json.loads((tmp_path / "ppo" / "arm.json").read_text())["runs"]
    assert [r["seed"] for r in runs] == [10, 11]  # a later invocation's seed joins the earlier one's
