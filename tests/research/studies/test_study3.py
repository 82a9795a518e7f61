"""Study 3 as an experiment (research/studies/study3.py): the oracle's table from the CNN's measured rung, the
per-policy figures and the paired effect by hand, and the quick mode end to end (training resumed, other settings
refused, the render-mode check on the bus)."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import stats

from research.studies import study3
from tests.conftest import ROOT


def half(frames: int, hits: int, conf):
    return {"frames_with_diver": frames, "detections": hits, "mean_confidence": conf}


WEAKNESS = {"region": "left_half", "command": "calibrate --weakness left_half", "rungs": [
    {"camera": {"fog_blur_sigma_px": 1.0, "fog_noise_std_dn": 8.0},
     "cells": [{"distance_m": [2.5, 3.5], "weak": half(500, 499, 0.9), "clear": half(500, 500, 0.92)},
               {"distance_m": [3.5, 5.0], "weak": half(500, 480, 0.88), "clear": half(500, 500, 0.9)}]},
    {"camera": {"fog_blur_sigma_px": 8.0, "fog_noise_std_dn": 64.0},
     "cells": [{"distance_m": [2.5, 3.5], "weak": half(500, 289, 0.886), "clear": half(500, 450, 0.94)},
               {"distance_m": [3.5, 5.0], "weak": half(400, 0, None), "clear": half(500, 420, 0.9)}]}]}


def test_the_oracle_table_is_the_measured_rung_with_the_weak_half_as_the_fog_cells():
    from sim.oracle import MissTable

    table = study3.weakness_table(WEAKNESS, {"fog_blur_sigma_px": 8.0, "fog_noise_std_dn": 64.0})
    assert table["distance_edges_m"] == [2.5, 3.5, 5.0] and table["turbidities"] == [0.0]
    missed = MissTable(table)
    # Laplace's (misses + 1) / (frames + 2), as the committed calibration; a cell without detections takes the
    # nearest measured confidence (MissTable's rule)
    assert missed.lookup(True, 0.0, 3.0) == pytest.approx((212 / 502, 0.886))
    assert missed.lookup(False, 0.0, 3.0) == pytest.approx((51 / 502, 0.94))
    assert missed.lookup(True, 0.0, 4.25) == pytest.approx((401 / 402, 0.886))
    assert missed.lookup(False, 0.0, 9.0) == pytest.approx((81 / 502, 0.9))  # beyond the last cell: clamped
    with pytest.raises(ValueError, match="not in the measurement"):
        study3.weakness_table(WEAKNESS, {"fog_blur_sigma_px": 6.0, "fog_noise_std_dn": 48.0})


BANDED = {"region": "left_half", "command": "calibrate --weakness left_half --banded-table", "rungs": [
    {"camera": {"fog_blur_sigma_px": 8.0, "fog_noise_std_dn": 64.0}, "abs_x_c_edges": [0.0, 0.2, 1.0],
     "cells": [{"distance_m": d, "abs_x_c": b, "weak": half(500, hits, 0.7), "clear": half(500, 500, 0.8)}
               for d, near_far in (([2.5, 3.5], (440, 240)), ([3.5, 4.5], (270, 20))) for b, hits in
               zip(([0.0, 0.2], [0.2, 1.0]), near_far)]}]}


def test_a_banded_measurement_gives_a_banded_table_looked_up_by_the_box_centres_distance_from_the_line():
    """calibrate --banded-table's cells (distance x band): the table keeps the bands, and at a cell's distance and
    band centres the oracle's miss rate is that cell's (misses + 1) / (frames + 2); between band centres, linear."""
    from sim.oracle import MissTable

    table = study3.weakness_table(BANDED, {"fog_blur_sigma_px": 8.0, "fog_noise_std_dn": 64.0})
    assert table["distance_edges_m"] == [2.5, 3.5, 4.5] and table["abs_x_c_edges"] == [0.0, 0.2, 1.0]
    missed = MissTable(table)
    near, far = 61 / 502, 261 / 502  # 2.5-3.5 m: 440 and 240 of 500 found
    assert missed.lookup(True, 0.0, 3.0, 0.1)[0] == pytest.approx(near)
    assert missed.lookup(True, 0.0, 3.0, 0.6)[0] == pytest.approx(far)
    assert missed.lookup(True, 0.0, 3.0, 0.35)[0] == pytest.approx(near + (far - near) * 0.25 / 0.5)
    assert missed.lookup(True, 0.0, 4.0, 0.6)[0] == pytest.approx(481 / 502)
    assert missed.lookup(False, 0.0, 4.0, 0.05) == pytest.approx((1 / 502, 0.8))


def test_the_report_states_the_measured_weakness_per_cell_with_its_wilson_interval(tmp_path, monkeypatch):
    """Done-when of issue 23: the CNN's recall and confidence in the weak half are in the report itself."""
    table = study3.weakness_table(WEAKNESS, {"fog_blur_sigma_px": 8.0, "fog_noise_std_dn": 64.0})
    (tmp_path / "t.json").write_text(json.dumps(table))
    monkeypatch.setattr(study3, "ROOT", tmp_path)
    lines = study3.weakness_report({"tables": {"left": "t.json"}})
    rows = [line for line in lines if line.startswith("| 2.5-3.5") or line.startswith("| 3.5-5")]
    def wilson(k, n):
        ci = stats.binomtest(k, n).proportion_ci(method="wilson")
        return f"[{ci.low:.3f}, {ci.high:.3f}]"

    assert rows[0] == f"| 2.5-3.5 | 0-1 | 0.578 {wilson(289, 500)} / 0.886 | 0.900 {wilson(450, 500)} / 0.940 | 0.94 x |"
    assert rows[1] == f"| 3.5-5 | 0-1 | 0.000 {wilson(0, 400)} / none | 0.840 {wilson(420, 500)} / 0.900 | none |"


def record(frames, visible, x_mean, hist_left, hist_right, events):
    hist = [0] * 40
    hist[10], hist[30] = hist_left, hist_right
    return {"frames": frames, "visible_frames": visible, "target_x_mean": x_mean, "target_x_hist": hist,
            "immediate_reward_yaw": 0.5, "immediate_reward_pitch": 0.7, "resets": events,
            "loss_events": {t: {"events": events} for t in ("20", "100", "250")}}


def test_policy_figures_by_hand():
    """Two trials of 9,000 frames (0.2 h in all): x_c weighted by tracked frames, the weak half's share from the
    histogram's halves (its edge at x_c = 0), events per hour."""
    records = [record(9000, 8000, -0.1, 6000, 2000, 3), record(9000, 6000, 0.2, 1000, 5000, 1)]
    left = study3.policy_figures(records, "left")
    assert left["mean_x_c"] == pytest.approx((8000 * -0.1 + 6000 * 0.2) / 14000)
    assert left["weak_half_share"] == pytest.approx(7000 / 14000)
    assert left["tracked_share"] == pytest.approx(14000 / 18000)
    assert left["loss_events_per_h"]["250"] == pytest.approx(4 / 0.2)
    assert study3.policy_figures(records, "right")["weak_half_share"] == pytest.approx(7000 / 14000)
    assert study3.policy_figures(records[:1], "right")["weak_half_share"] == pytest.approx(2000 / 8000)


def test_a_bus_trials_figures_have_no_loss_events_and_the_rest_as_the_engines():
    """The bus trials' metrics keep no per-frame series: their figures leave loss events out, not as zero."""
    records = [record(9000, 8000, -0.1, 6000, 2000, 3), record(9000, 6000, 0.2, 1000, 5000, 1)]
    bus = [{k: v for k, v in r.items() if k not in ("loss_events", "resets")} for r in records]
    figures = study3.policy_figures(bus, "left")
    assert "loss_events_per_h" not in figures and "resets" not in figures
    assert figures == {k: v for k, v in study3.policy_figures(records, "left").items()
                       if k not in ("loss_events_per_h", "resets")}


def test_the_render_evaluation_repeats_both_arms_of_a_side_where_one_disagrees():
    check = {"left-with": {"agree": True}, "left-without": {"agree": False},
             "right-with": {"agree": True}, "right-without": {"agree": True}}
    assert study3.sides_to_render(check, "disagreeing") == ["left"]
    assert study3.sides_to_render(check, "all") == ["left", "right"]
    assert study3.sides_to_render({k: {"agree": True} for k in check}, "disagreeing") == []


def test_the_effect_is_paired_by_training_seed():
    with_term, without = [0.05, 0.02, 0.04, 0.01, 0.03], [0.01, 0.03, 0.00, 0.00, 0.02]
    d = np.subtract(with_term, without)
    e = study3.effect(with_term, without)
    assert e["per_seed"] == pytest.approx(d.tolist()) and e["mean"] == pytest.approx(d.mean())
    half_width = stats.t.ppf(0.975, 4) * d.std(ddof=1) / np.sqrt(5)
    assert e["t_ci95"] == pytest.approx([d.mean() - half_width, d.mean() + half_width])
    assert e["bootstrap_ci95"][0] <= d.mean() <= e["bootstrap_ci95"][1]


def test_quick_study3_runs_resumes_refuses_other_settings_and_checks_render_mode(tmp_path):
    out = tmp_path / "s3"
    run = subprocess.run([sys.executable, "-m", "research.studies.study3", "--quick", "--render-check", "--out", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout + run.stderr
    report = (out / "report.md").read_text()
    for arm in ("left-with", "left-without", "right-with", "right-without"):
        assert f"| {arm} |" in report
    assert "| left |" in report and "| right |" in report and "Mirror control" in report
    results = json.loads((out / "study3.json").read_text())
    # the tables are the committed measurement's (8, 64) cells
    measured = json.loads((study3.WEAKNESS_TABLES / "weakness-blur-left_half.json").read_text())
    rung = next(r for r in measured["rungs"] if r["camera"] == {"fog_blur_sigma_px": 8.0, "fog_noise_std_dn": 64.0})
    table = json.loads((out / "oracle-table-left.json").read_text())
    weak = rung["cells"][0]["weak"]
    assert table["cells"][0]["fog"] and table["cells"][0]["miss_rate"] == pytest.approx(
        (weak["frames_with_diver"] - weak["detections"] + 1) / (weak["frames_with_diver"] + 2))
    # each arm trained in its condition from its seed's shared pre-training
    for side, term in study3.ARMS:
        folder = out / "training" / "seed0" / study3.arm_name(side, term)
        condition = json.loads((folder / "train.json").read_text())["condition"]
        assert condition["world"]["camera"]["fog_region"] == study3.SIDES[side]
        assert condition["world"]["oracle"]["calibration_file"].endswith(f"oracle-table-{side}.json")
        assert condition["reward"]["confidence_weight"] == (1.0 if term else 0.0)
        assert (folder / "pretrained.pt").read_bytes() == (out / "training" / "seed0" / "shared" / "pretrained.pt").read_bytes()
    for name, per_seed in results["figures"].items():
        assert len(per_seed) == 1 and -1.0 <= per_seed[0]["mean_x_c"] <= 1.0, name
        assert sum(r["frames"] for r in results["records"][name][0]) == 300
    check = results["render_check"]
    assert set(check) == {study3.arm_name(s, t) for s, t in study3.ARMS}
    summary = json.loads((out / "render_check" / "left-with" / "trial0" / "summary.json").read_text())
    assert "--backend cnn" in summary["command"] and "--fog-region left_half" in summary["command"]
    assert "--training false" in summary["command"]  # greedy: fixed weights, as the oracle trials beside them
    assert "sim:--fog-blur-sigma-px" in summary["command"] and summary["metrics"]["frames"] == study3.QUICK.render_frames
    # a second run reuses the trained policies and the render check's trials, and repeats the held-out
    # evaluation on the bus; other settings in the same folder are refused in one line
    stamp = (out / "training" / "seed0" / "left-with" / "stage3.pt").stat().st_mtime_ns
    trial_stamp = (out / "render_check" / "left-with" / "trial0" / "summary.json").stat().st_mtime_ns
    again = subprocess.run([sys.executable, "-m", "research.studies.study3", "--quick", "--render-eval", "all",
                            "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert (out / "training" / "seed0" / "left-with" / "stage3.pt").stat().st_mtime_ns == stamp
    assert (out / "render_check" / "left-with" / "trial0" / "summary.json").stat().st_mtime_ns == trial_stamp
    rendered = json.loads((out / "study3.json").read_text())["render_evaluation"]
    assert set(rendered["figures"]) == set(check) and rendered["seeds"] == 1
    trials = [json.loads((out / "render_eval" / "right-without" / "seed0" / f"trial{i}" / "summary.json").read_text())
              for i in range(study3.QUICK.eval_trials)]
    assert f"--seed {study3.EVAL_SEED0}" in trials[0]["command"]  # the held-out seeds, not the check's
    assert study3.EVAL_SEED0 != study3.RENDER_SEED0
    assert "--fog-region right_half" in trials[0]["command"] and "policies/right-without/seed0.pt" in trials[0]["command"]
    assert all(t["metrics"]["frames"] == study3.QUICK.eval_frames for t in trials)
    visible = [t["metrics"]["visible_frames"] for t in trials]
    by_hand = sum(t["metrics"]["target_x_mean"] * v for t, v in zip(trials, visible)) / sum(visible) if sum(visible) else 0.0
    assert rendered["figures"]["right-without"][0]["mean_x_c"] == pytest.approx(by_hand)
    assert rendered["effects"]["right"]["mean"] == pytest.approx(
        rendered["figures"]["right-with"][0]["mean_x_c"] - rendered["figures"]["right-without"][0]["mean_x_c"])
    assert "## The held-out evaluation in render mode" in (out / "report.md").read_text()
    other = subprocess.run([sys.executable, "-m", "research.studies.study3", "--out", str(out)],
                           cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert other.returncode == 2 and "other settings" in other.stderr
    said = [line for line in other.stderr.splitlines() if line.strip() and not line.startswith("pybullet build time")
            and "against the tree" not in line]
    assert len(said) == 1, other.stderr  # (pybullet's import banner and the tables' provenance warnings aside)
    assert sorted(p.name for p in (out / "training").iterdir()) == ["seed0"]  # refused before any seed trained


def test_tables_come_from_the_named_measurement_and_a_folder_keeps_its_own(tmp_path):
    """The tables are made from results/study3/<measurement>-<region>.json; a folder trained on one measurement's
    tables refuses another's (its stages would be reused on the wrong weakness)."""
    import dataclasses

    cfg = study3.Study3Config()
    iou = dataclasses.replace(cfg, measurement="weakness-iou-blur")
    paths = study3.write_tables(iou, tmp_path)
    measured = json.loads((study3.WEAKNESS_TABLES / "weakness-iou-blur-left_half.json").read_text())
    assert json.loads(paths["left"].read_text()) == study3.weakness_table(measured, study3.camera_fields(cfg))
    assert study3.write_tables(iou, tmp_path) == paths  # the same measurement again: fine
    with pytest.raises(ValueError, match="another measurement's table"):
        study3.write_tables(cfg, tmp_path)


def test_a_weakness_measurement_that_cannot_vouch_for_the_tree_is_said(tmp_path, capsys):
    """Measurements made before tables recorded their inputs say so; one whose measured input changed names it;
    a current one is silent (the CNN's weights and the calibrate source, hashed now)."""
    from services.runtime.provenance import record

    old = {"command": "python -m research.detector.calibrate --weakness left_half --frames-per-cell 500"}
    assert "before tables recorded their inputs" in study3.provenance_warning(old, "w-left_half.json")
    assert "--frames-per-cell 500" in study3.provenance_warning(old, "w-left_half.json")
    current = {"provenance": record("x", ["research/detector/calibrate.py"])}
    assert study3.provenance_warning(current, "w.json") is None
    changed = {"provenance": {**current["provenance"], "inputs_sha256": {"research/detector/calibrate.py": "0" * 64}}}
    assert study3.provenance_warning(changed, "w.json") == (
        "study3: w.json is stale, changed since it was measured: research/detector/calibrate.py (rerun its command "
        "to check it against the tree)")
    study3.write_tables(dataclasses.replace(study3.Study3Config(), measurement="weakness-iou-blur"), tmp_path)
    said = capsys.readouterr().err
    assert said.count("weakness-iou-blur-") == 2 and "\n" in said  # one line per side
