"""A new user's first hour: dry runs on the main job's own logs, --dry-run anywhere, failing fast with
the reason, help that shows defaults, reports that say what ran. Each stack runs on the isolated bus."""
import json
import os
import subprocess
import sys
import time

import pytest

from services.pid.core import PidConfig
from tests.conftest import ROOT


def run(cmd, timeout=240, **kw):
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    """Two short main-job runs: one with the oracle backend (detections, no images), one with the CNN."""
    if not os.environ.get("AQUATRACK_ISOLATED"):
        pytest.fail("run inside deploy/isolated-bus.sh (the README's test command does)")
    base = tmp_path_factory.mktemp("runs")
    logs = {}
    for backend, frames in (("oracle", 150), ("cnn", 60)):
        out = base / backend
        res = run([sys.executable, "-m", "services.launcher", "--frames", str(frames), "--backend", backend,
                   "--quiet", "--report-dir", str(out)])
        assert res.returncode == 0, res.stdout + res.stderr
        logs[backend] = out / "run.lcmlog"
    return logs


def dry_run(args, tmp_path):
    res = run([str(ROOT / "deploy" / "start-robot.sh"), *args, "--no-record", "--quiet", "--report-dir",
               str(tmp_path / "dry")])
    summary = tmp_path / "dry" / "summary.json"
    return res, json.loads(summary.read_text()) if summary.is_file() else None


def test_dry_run_on_the_main_jobs_oracle_log_picks_the_oracle_and_says_it_is_open_loop(sim_logs, tmp_path):
    res, summary = dry_run(["--dry-run", str(sim_logs["oracle"])], tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    cfg, dry = summary["config"], summary["dry_run"]
    assert cfg["backend"] == "oracle" and cfg["replay"] == str(sim_logs["oracle"])
    assert cfg["bus"] != "host network"  # a dry run never runs on the robot's network
    assert summary["metrics"]["frames"] >= 140  # the frames were tracked, not stuck at 0
    assert dry["open_loop"] and dry["robot_cmd_count"] >= 140
    # paced by message time: 150 frames at 25 Hz take about 6 s, not the fraction of it lockstep recorded
    assert 15 <= dry["robot_cmd_hz"] <= 40, dry
    assert dry["frame_to_cmd_latency_ms_median"] is not None
    md = (tmp_path / "dry" / "summary.md").read_text()
    assert "open loop" in md and "ROBOT_CMD" in md and "mux reasons" in md
    # the robot's safe defaults, printed and recorded
    assert "DQN learning off" in res.stdout
    assert cfg["mode"] == "pid_only" and cfg["dqn_learning"] is False and cfg["shield_exploration"] == "none"


def test_dry_run_on_a_cnn_log_picks_the_cnn(sim_logs, tmp_path):
    res, summary = dry_run(["--dry-run", str(sim_logs["cnn"])], tmp_path)  # paced: images at 25 Hz
    assert res.returncode == 0, res.stdout + res.stderr
    assert summary["config"]["backend"] == "cnn" and summary["metrics"]["frames"] >= 50


@pytest.mark.parametrize("position", ["first", "middle", "last"])
def test_dry_run_anywhere_never_reaches_the_real_robot_path(sim_logs, tmp_path, position):
    log = str(sim_logs["oracle"])
    args = {"first": ["--dry-run", log, "--backend", "oracle", "--replay-speed", "0"],
            "middle": ["--backend", "oracle", "--dry-run", log, "--replay-speed", "0"],
            "last": ["--backend", "oracle", "--replay-speed", "0", "--dry-run", log]}[position]
    res, summary = dry_run(args, tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    assert summary["config"]["replay"] == log and summary["config"]["bus"] == "private network namespace"
    assert "camera" not in summary["restarts"]  # the camera service (real hardware) never started


def test_dry_run_that_cannot_work_stops_with_one_line(sim_logs, tmp_path):
    res, summary = dry_run(["--backend", "cnn", "--dry-run", str(sim_logs["oracle"])], tmp_path)
    assert res.returncode == 2 and summary is None
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and "ORACLE_DETECTIONS" not in err[0] or "oracle backend" in err[0], res.stderr
    assert "Traceback" not in res.stderr
    res, _ = dry_run(["--dry-run", str(tmp_path / "missing.lcmlog")], tmp_path)
    assert res.returncode == 2 and "no such file" in res.stderr and "Traceback" not in res.stderr


def test_the_log_holds_every_message_of_a_lockstep_run(sim_logs):
    """lcm-logger stopped after the stack: each per-frame channel has one message per simulated frame."""
    from collections import Counter

    import lcm

    counts = Counter(event.channel for event in lcm.EventLog(str(sim_logs["oracle"]), "r"))
    per_frame = ("ORACLE_DETECTIONS", "DETECTIONS", "TRACKS", "PID_RATE", "PID_SPEED", "DQN_RATE", "SPIRAL_RATE",
                 "ROBOT_CMD", "MUX_STATUS", "ROBOT_STATE", "DEPTH", "SIM_TICK", "LEARNER_STATS")
    assert {c: counts[c] for c in per_frame} == {c: 150 for c in per_frame}
    summary = json.loads((sim_logs["oracle"].parent / "summary.json").read_text())
    assert summary["cpu"]["cpu_s"]["lcm-logger"] > 0  # the logger itself, not a wrapper waiting for it


@pytest.mark.parametrize("speed", ["0", "8"])
def test_a_fast_dry_run_plays_and_answers_every_frame_of_the_log(sim_logs, tmp_path, speed):
    """As fast as the stack answers (0) or faster than it may keep up (8): the player waits for each
    frame's ROBOT_CMD, so every recorded frame is played and answered, and the rates are the real ones."""
    res, summary = dry_run(["--dry-run", str(sim_logs["oracle"]), "--replay-speed", speed], tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    dry = summary["dry_run"]
    assert dry["frames_in_log"] == dry["frames_played"] == dry["frames_seen"] == 150, dry
    assert dry["frames_unanswered"] == 0 and dry["log_damage"] is None
    assert dry["frames_per_s"] > 0 and dry["real_time_factor"] > 0
    assert dry["real_time_factor"] == pytest.approx(dry["frames_per_s"] / 25.0, rel=0.1)
    assert summary["metrics"]["mux_share"].get("stop", 0.0) < 0.05, summary["metrics"]["mux_share"]
    assert "played 150 of 150 frames" in res.stdout


FLIPPED_BYTES = 200


def damaged_copy(log, tmp_path, how: str):
    data = bytearray(log.read_bytes())
    if how == "flipped":
        for k in range(FLIPPED_BYTES):  # flipped a third of the way in
            data[len(data) // 3 + k] ^= 0xFF
    else:
        data = data[: len(data) * 2 // 3]
    out = tmp_path / f"{how}.lcmlog"
    out.write_bytes(bytes(data))
    return out


def frames_whose_header_is_flipped(log) -> int:
    """Frame events of the original log whose header (sync word to channel name, 28 bytes + name) lies in
    the flipped span: no reader can find them again. Offsets are read from LCM's own reader."""
    import lcm

    from services.runtime import channels as ch

    start = log.stat().st_size // 3
    flipped = range(start, start + FLIPPED_BYTES)
    reader, begin, hit = lcm.EventLog(str(log), "r"), 0, 0
    for event in reader:
        header_end = begin + 28 + len(event.channel)
        if event.channel == ch.ORACLE_DETECTIONS and begin < flipped.stop and header_end > flipped.start:
            hit += 1
        begin = reader.tell()
    reader.close()
    return hit


@pytest.mark.parametrize("how", ["flipped", "truncated"])
def test_a_damaged_log_is_refused_with_where_and_what_is_lost_unless_accepted(sim_logs, tmp_path, how):
    log = damaged_copy(sim_logs["oracle"], tmp_path, how)
    res, summary = dry_run(["--dry-run", str(log), "--replay-speed", "0"], tmp_path)
    assert res.returncode == 2 and summary is None, res.stdout + res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert "unreadable from byte" in line and "frames past it are lost" in line and "--accept-damaged-log" in line
    assert "Traceback" not in res.stderr
    res, summary = dry_run(["--dry-run", str(log), "--replay-speed", "0", "--accept-damaged-log"], tmp_path)
    assert res.returncode == 0, res.stdout + res.stderr
    dry = summary["dry_run"]
    assert 0 < dry["frames_played"] < 150 and dry["frames_unanswered"] == 0 and "unreadable from byte" in dry["log_damage"]
    if how == "flipped":  # the events past the damage are still there: counted as lost
        assert dry["frames_in_log"] == 150 - frames_whose_header_is_flipped(sim_logs["oracle"])
        assert dry["frames_played"] + dry["frames_lost_to_damage"] == dry["frames_in_log"]
    else:  # what was never written cannot be counted: the log says it was cut off
        assert dry["frames_in_log"] == dry["frames_played"] and "truncated" in dry["log_damage"]
    assert "damaged log" in (tmp_path / "dry" / "summary.md").read_text()


def test_a_folder_given_as_the_log_says_so(tmp_path):
    res, _ = dry_run(["--dry-run", str(tmp_path)], tmp_path)
    assert res.returncode == 2 and "is a folder, not an lcm-log" in res.stderr and "Traceback" not in res.stderr


def test_record_video_explains_an_oracle_log(sim_logs, tmp_path):
    res = run([sys.executable, "-m", "services.tools.record_video", str(sim_logs["oracle"]), "--out",
               str(tmp_path / "v.mp4")])
    assert res.returncode == 1 and "oracle backend" in res.stderr and "--backend cnn" in res.stderr
    res = run([sys.executable, "-m", "services.tools.record_video", str(sim_logs["cnn"]), "--out",
               str(tmp_path / "v.mp4")])
    assert res.returncode == 0 and (tmp_path / "v.mp4").stat().st_size > 1000, res.stderr


def test_bad_scenario_stops_at_once_with_the_valid_list():
    t0 = time.monotonic()
    res = run([str(ROOT / "deploy" / "start-sim.sh"), "--scenario", "foo", "--no-record"], timeout=60)
    assert time.monotonic() - t0 < 10.0
    assert res.returncode != 0
    line = res.stderr.strip().splitlines()[-1]
    assert "foo" in line and all(name in line for name in ("random", "straight", "circle", "static"))
    assert len(res.stderr.strip().splitlines()) == 1


def test_a_bad_service_value_is_one_line_before_anything_starts(tmp_path):
    """The service's own parser checks the value in the launcher: nothing starts, no report folder."""
    t0 = time.monotonic()
    res = run([sys.executable, "-m", "services.launcher", "--frames", "100", "--no-record", "--quiet",
               "--extra", "pid:--yaw-kp=abc", "--report-dir", str(tmp_path / "report")], timeout=120)
    assert time.monotonic() - t0 < 30.0
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == ["launcher: pid: argument --yaw-kp: invalid float value: 'abc' "
                                               "(python -m services.pid --help)"]
    assert not (tmp_path / "report").exists()


@pytest.mark.parametrize("cmd, expect", [
    (["deploy/start-sim.sh", "--help"], ["(default: random)", "(default: 4500)", "(default: the sim's own, coupled)",
                                         "--log-level", "turn it on"]),
    (["deploy/start-robot.sh", "--help"], ["--dry-run LOG", "--mode pid_only", "--training false", "(default:"]),
    ([sys.executable, "-m", "sim.step_response", "--help"], ["(default: 0.3)", "--hydro", "delay figure"]),
    ([sys.executable, "-m", "services.tools.record_video", "--help"], ["oracle backend", "(default: 25.0)"]),
    ([sys.executable, "-m", "services.pid", "--help"], ["(default: 0.6)", "(default: INFO)"]),
])
def test_help_texts_show_defaults_and_whole_descriptions(cmd, expect):
    res = run(cmd, timeout=120)
    assert res.returncode == 0, res.stderr
    for text in expect:
        assert text in res.stdout, (text, res.stdout[-2000:])


def test_summary_carries_the_resolved_config(sim_logs):
    summary = json.loads((sim_logs["oracle"].parent / "summary.json").read_text())
    cfg = summary["config"]
    assert cfg["scenario"] == "random" and cfg["seed"] == 0 and cfg["mode"] == "shared" and cfg["backend"] == "oracle"
    assert cfg["policy"].endswith("dqn_h20.pt") and cfg["dqn_learning"] is True
    # the shipped policy has trained past the 20,000-step decay: its epsilon stays at the end value
    assert cfg["dqn_exploration"].startswith("epsilon 0.02 throughout") and "p = 0.3" in cfg["shield_exploration"]
    assert cfg["clock"] == "lockstep" and cfg["hydro"] == "coupled"
    md = (sim_logs["oracle"].parent / "summary.md").read_text()
    head = md.split("- command:")[0]
    for row in ("| scenario | random |", "| mode | shared |", "| dqn_learning | True |", "| backend | oracle |",
                "| clock | lockstep |"):
        assert row in head
    # every service log keeps its resolved config line
    assert f'"yaw_kp": {json.dumps(PidConfig().yaw_kp)}' in (sim_logs["oracle"].parent / "pid.log").read_text()


def test_hz_warns_about_a_channel_far_above_its_rate():
    from services.tools.hz import rate_line

    assert "WARNING" in rate_line("TRACKS", 437.0, 100.0) and "services.tools.play" in rate_line("TRACKS", 437.0, 100.0)
    assert "WARNING" not in rate_line("TRACKS", 25.2, 100.0)
