"""Study 3's mechanism design (research/studies/study3_mechanism.py): its statistics by hand, each condition's
settings, and the pilot's quick mode end to end."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from research.studies import study3_mechanism as mech


def test_the_seeds_rule_by_hand():
    """PLAN.md: n = ceil(2 ((1.95996 + 0.84162) SD / d)^2); SD 0.35, d 0.35: 15.7 -> 16 per side, 8 with the
    mirror (SD / sqrt 2), so the clip's 20; d 0.19: 53.3 -> 54 per side, 27 with the mirror."""
    a = mech.seeds_needed(0.35, 0.35)
    assert (a["per_side"], a["mirror"], a["chosen"]) == (16, 8, 20)
    b = mech.seeds_needed(0.35, 0.19)
    assert (b["per_side"], b["mirror"], b["chosen"]) == (54, 27, 27)
    assert mech.seeds_needed(0.35, 0.05)["chosen"] == 40
    # a measured mirror SD above SD / sqrt 2 (the sides share a seed's stage 1) is the one taken: 0.35 as well -> 54
    c = mech.seeds_needed(0.35, 0.19, sd_mirror=0.35)
    assert (c["mirror"], c["mirror_sd"], c["chosen"]) == (54, 0.35, 40)
    z = 1.959964 + 0.841621
    assert b["detectable_d_at_40"]["per_side"] == pytest.approx(z * 0.35 * math.sqrt(2 / 40), rel=1e-5)


def test_holm_by_hand():
    assert mech.holm({"a": 0.01, "b": 0.04, "c": 0.03}) == pytest.approx({"a": 0.03, "b": 0.06, "c": 0.06})
    assert mech.holm({"a": 0.5, "b": 0.6}) == pytest.approx({"a": 1.0, "b": 1.0})


def test_the_spread_of_a_histogram_by_hand():
    """x_c at -0.525 and +0.525 (bins 9 and 30 of 40 over [-1, 1]) in equal numbers: SD 0.525, less the bins' width
    correction (0.05^2 / 12)."""
    hist = np.zeros(40, int)
    hist[9], hist[30] = 100, 100
    assert mech.spread([{"target_x_hist": hist.tolist()}]) == pytest.approx(math.sqrt(0.525 ** 2 - 0.05 ** 2 / 12))


def test_each_condition_sets_what_the_plan_says(tmp_path):
    from sim.core import WorldParams

    cfg = mech.MechanismConfig()
    tables = {"left": tmp_path / "left.json", "right": tmp_path / "right.json"}
    factor = mech.condition(cfg, "factor", "left", True, tables)
    assert factor.world == WorldParams() and factor.reward.confidence_weight == 1.0
    assert (factor.detector.weak_half, factor.detector.weak_half_confidence_factor) == ("left_half", 0.5)
    misses = mech.condition(cfg, "misses", "right", False, tables)
    assert misses.detector.weak_half == "" and misses.reward.confidence_weight == 0.0
    assert misses.world.camera.fog_region == "right_half" and misses.world.oracle.calibration_file.endswith("right.json")
    both = mech.condition(cfg, "both", "right", True, tables)
    assert both.world == misses.world and both.detector.weak_half == "right_half"
    assert mech.toward_clear("left") == 1.0 and mech.toward_clear("right") == -1.0


@pytest.fixture(scope="module")
def quick_pilot(tmp_path_factory):
    out = tmp_path_factory.mktemp("mechanism") / "pilot"
    assert mech.main(["pilot", "--quick", "--out", str(out), "--workers", "1"]) == 0
    return out


def test_the_quick_pilot_trains_the_factor_arms_and_sizes_the_main_run(quick_pilot):
    out = quick_pilot
    results = json.loads((out / "mechanism.json").read_text())
    assert results["seeds"] == [30, 31] and list(results["conditions"]) == ["factor"]
    c = results["conditions"]["factor"]
    for side in ("left", "right"):
        with_term = [p["mean_x_c"] for p in c["figures"][f"{side}-with"]]
        without = [p["mean_x_c"] for p in c["figures"][f"{side}-without"]]
        expected = mech.toward_clear(side) * (np.asarray(with_term) - np.asarray(without))
        assert c["sides"][side]["per_seed"] == pytest.approx(expected.tolist())
    arm = json.loads((out / "training" / "seed30" / "factor" / "right-with" / "train.json").read_text())
    assert arm["condition"]["detector"]["weak_half"] == "right_half"
    assert MIN <= results["power"]["chosen"] <= MAX
    assert "the main run takes" in (out / "report.md").read_text()


MIN, MAX = mech.MIN_SEEDS, mech.MAX_SEEDS


def test_the_main_run_needs_its_seeds_from_the_pilot(capsys):
    assert mech.main(["main", "--quick"]) == 2
    assert "--seeds N" in capsys.readouterr().err


def test_the_committed_pilots_report_regenerates_byte_for_byte_from_its_summary(tmp_path, capsys):
    """results/study3/mechanism-pilot: report.md again from mechanism.json alone equals the committed report;
    a folder without a summary, or a summary without its command, is a one-line error."""
    import shutil

    from tests.conftest import ROOT

    committed = ROOT / "results" / "study3" / "mechanism-pilot"
    shutil.copy(committed / "mechanism.json", tmp_path / "mechanism.json")
    assert mech.main(["report", "--out", str(tmp_path)]) == 0
    assert (tmp_path / "report.md").read_bytes() == (committed / "report.md").read_bytes()
    (tmp_path / "mechanism.json").write_text(json.dumps({"config": {}}))
    assert mech.main(["report", "--out", str(tmp_path)]) == 2
    assert mech.main(["report", "--out", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("study3_mechanism: ") for line in err)


def test_the_render_check_runs_each_factor_arm_on_the_bus_beside_the_engine(quick_pilot, tmp_path, monkeypatch):
    """``render`` on a quick pilot: per arm its first seed's policy on render_trials bus trials (here the bus
    stubbed by the engine's own figures, so every arm agrees; the bus trial's arguments parsed by the launcher's
    and the detector's own parsers), the rows and the report section; a folder without a run is one line."""
    import shlex

    from research.harness import bus
    from services.detector.__main__ import build_parser as detector_parser
    from services.launcher.cli import build_parser as launcher_parser

    out = tmp_path / "pilot"
    out.mkdir()
    (out / "mechanism.json").write_bytes((quick_pilot / "mechanism.json").read_bytes())
    calls = []

    def fake_trial(folder, args):
        calls.append(args)
        ns = launcher_parser().parse_args(args)
        extras = [a.split(":", 1)[1] for a in ns.extra if a.startswith("detector:")]
        detector = detector_parser().parse_args(extras)
        assert (detector.weak_half, detector.weak_half_confidence_factor) in {("left_half", 0.5), ("right_half", 0.5)}
        seed, side = int(args[args.index("--seed") + 1]), detector.weak_half.split("_")[0]
        policy = mech.ROOT / args[args.index("--policy") + 1]
        engine = mech.evaluate([policy], mech.QUICK, "factor", side, {}, seed, 1, mech.QUICK.render_frames)[0][0]
        return {"metrics": engine}

    monkeypatch.setattr(bus, "run_trial", fake_trial)
    assert mech.main(["render", "--out", str(out), "--workers", "1"]) == 0
    check = json.loads((out / "mechanism.json").read_text())["render_check"]
    assert len(calls) == 4 * mech.QUICK.render_trials and check["trials"] == mech.QUICK.render_trials
    assert all("--backend cnn" in shlex.join(a) and "--frames 60" in shlex.join(a) for a in calls)
    for arm, row in check["arms"].items():
        assert row["policy"].endswith(f"factor/policies/{arm}/seed30.pt")
        assert row["render"] == pytest.approx(row["engine"]) and row["agree"]
    assert "The render-mode check of factor" in (out / "report.md").read_text()
    assert mech.main(["render", "--out", str(tmp_path / "none")]) == 2
