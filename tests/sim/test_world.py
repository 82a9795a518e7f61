"""Camera projection, diver scenarios, oracle detections and determinism of the whole world."""
import math

import numpy as np
import pytest

import aquatrack
from services.runtime import channels as ch
from sim.camera import Camera
from sim.core import SimConfig, SimCore, WorldParams
from sim.diver import DIVER_BOXES, Diver, DiverParams, DiverPose
from sim.params import CameraParams
from sim.swimmer import SwimmerSim


def hand_projected_box(diver_xyz, diver_yaw, cam_x, width=320, height=240, vfov_deg=60.0):
    """Pinhole by hand for a level robot at the origin facing +x: camera at (cam_x, 0, 0),
    f = (H/2)/tan(vfov/2), u = W/2 - f y/x, v = H/2 - f z/x over every diver box corner."""
    f = (height / 2) / math.tan(math.radians(vfov_deg) / 2)
    c, s = math.cos(diver_yaw), math.sin(diver_yaw)
    us, vs = [], []
    for _name, (cx, cy, cz), (hx, hy, hz), _rgba in DIVER_BOXES:
        for sx in (-1, 1):
            for sy in (-1, 1):
                for sz in (-1, 1):
                    px, py, pz = cx + sx * hx, cy + sy * hy, cz + sz * hz
                    x = diver_xyz[0] + c * px - s * py - cam_x
                    y = diver_xyz[1] + s * px + c * py
                    z = diver_xyz[2] + pz
                    us.append(width / 2 - f * y / x)
                    vs.append(height / 2 - f * z / x)
    return max(0, min(us)), max(0, min(vs)), min(width, max(us)), min(height, max(vs))


@pytest.fixture
def level_robot():
    sim = SwimmerSim()
    sim.reset(position_m=(0.0, 0.0, 0.0))
    return sim


@pytest.mark.parametrize("xyz,yaw", [((4.0, 0.5, 0.3), 0.0), ((3.0, -0.4, -0.2), 1.2), ((6.0, 0.0, 0.0), -0.5)])
def test_projected_box_matches_hand_pinhole_and_rendered_mask(level_robot, xyz, yaw):
    cam = Camera(CameraParams(), level_robot.client)
    pose = DiverPose(np.array(xyz), yaw, np.zeros(3))
    view = cam.target_view(level_robot.state(), pose)
    expected = hand_projected_box(xyz, yaw, CameraParams().mount_x_m)
    assert view.box == pytest.approx(expected, abs=1.0)
    _rgb, mask = cam.render(level_robot.state(), pose, np.random.default_rng(0))
    rows, cols = np.nonzero(mask)
    rendered = (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
    assert rendered == pytest.approx(view.box, abs=1.5)  # the renderer agrees with the geometry


def test_box_absent_out_of_view_and_fogged_out(level_robot):
    cam = Camera(CameraParams(), level_robot.client)
    behind = cam.target_view(level_robot.state(), DiverPose(np.array([-4.0, 0, 0]), 0.0, np.zeros(3)))
    assert behind.box is None
    far = cam.target_view(level_robot.state(), DiverPose(np.array([30.0, 0, 0]), 0.0, np.zeros(3)))
    assert far.box is None and far.visibility < CameraParams().min_visibility
    fog = Camera(CameraParams(fog_region="left", fog_attenuation_per_m=2.0), level_robot.client)
    left = fog.target_view(level_robot.state(), DiverPose(np.array([4.0, 1.8, 0]), 0.0, np.zeros(3)))
    assert left.in_fog and left.box is None
    right = fog.target_view(level_robot.state(), DiverPose(np.array([4.0, -1.0, 0]), 0.0, np.zeros(3)))
    assert right.box is not None and not right.in_fog


def test_fog_darkens_the_diver_in_the_fog_region(level_robot):
    pose = DiverPose(np.array([4.0, 1.6, 0.0]), 0.0, np.zeros(3))
    clear = Camera(CameraParams(), level_robot.client)
    foggy = Camera(CameraParams(fog_region="left"), level_robot.client)
    rgb_clear, mask = clear.render(level_robot.state(), pose, np.random.default_rng(0))
    rgb_fog, _ = foggy.render(level_robot.state(), pose, np.random.default_rng(0))
    water = np.asarray(CameraParams().water_rgb, float)
    contrast = [np.abs(img[mask].astype(float) - water).mean() for img in (rgb_clear, rgb_fog)]
    assert contrast[1] < 0.7 * contrast[0]


def test_random_diver_speeds_stay_in_the_specified_ranges():
    d = Diver("random", seed=3)
    speeds = []
    for _ in range(25 * 120):
        d.step(0.04)
        speeds.append(d.velocity_body.copy())
        assert -15.5 <= d.position[2] <= -1.5
    speeds = np.array(speeds)
    assert speeds[:, 0].min() >= 0.5 and speeds[:, 0].max() <= 0.8
    assert np.abs(speeds[:, 1]).max() <= 0.35 and np.abs(speeds[:, 2]).max() <= 0.35
    # piecewise constant: few distinct segments, not a new velocity every step
    changes = np.count_nonzero(np.any(np.diff(speeds, axis=0) != 0, axis=1))
    assert 120 / 6 - 2 <= changes <= 120 / 2 + 2


def test_unknown_scenario_and_parameter_errors_list_valid_names():
    with pytest.raises(KeyError, match="valid: .*circle.*random"):
        Diver("spinning", 0)
    core = SimCore()
    with pytest.raises(KeyError, match="valid: .*angular_damping_scale"):
        core.set_param("angular_dampening", 2.0)
    core.set_param("angular_damping_scale", 2.0)
    assert core.swimmer.damping[2] == pytest.approx(2 * core.world.swimmer.angular_damping_nms[2])


def scripted_run(world: WorldParams, frames: int):
    core = SimCore(world)
    trajectory = []
    cmd = aquatrack.robot_cmd_t()
    for k in range(frames):
        out = core.outputs()
        cmd.frame_seq = k
        cmd.speed_m_s = 0.6
        cmd.yaw_rate_rad_s = 0.3 * math.sin(k / 20)
        cmd.pitch_rate_rad_s = 0.1 * math.cos(k / 30)
        core.apply_command(cmd)
        core.advance()
        dets = out[ch.ORACLE_DETECTIONS]
        trajectory.append(out[ch.ROBOT_STATE].position_m + out[ch.ROBOT_STATE].orientation_xyzw
                          + [v for d in dets.detections for v in (d.x1, d.y1, d.x2, d.y2, d.confidence)])
    core.close()
    return trajectory


def test_same_seed_gives_bit_identical_trajectory_and_detections():
    world = WorldParams(sim=SimConfig(scenario="random", seed=11))
    a, b = scripted_run(world, 300), scripted_run(world, 300)
    assert a == b
    c = scripted_run(WorldParams(sim=SimConfig(scenario="random", seed=12)), 300)
    assert c != a


def test_oracle_misses_come_in_bursts_at_the_measured_rate_and_length():
    """The two-state chain: stationary miss share = the table's rate, mean miss run = the configured one."""
    from services.runtime.config import replace
    from sim.camera import TargetView
    from sim.oracle import MissTable, OracleDetector, OracleParams

    edges = [1.6, 5.0, 12.0]
    cells = [{"fog": fog, "turbidity": 0.0, "distance_m": [lo, hi], "miss_rate": 0.3, "mean_confidence": 0.8}
             for fog in (False, True) for lo, hi in zip(edges[:-1], edges[1:])]
    table = MissTable({"distance_edges_m": edges, "turbidities": [0.0], "cells": cells})
    params = replace(OracleParams(), mean_miss_run_frames=6.0, false_positive_rate=0.0)
    det = OracleDetector(params, 320, 240, seed=4, table=table)
    view = TargetView((140.0, 100.0, 180.0, 140.0), 8.0, math.exp(-0.12 * 8), False)
    p_miss = det.miss_probability(view)
    assert p_miss == pytest.approx(0.3)
    missed = [not det.detect(view) for _ in range(40_000)]
    runs, run = [], 0
    for m in missed:
        if m:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    assert np.mean(missed) == pytest.approx(p_miss, abs=0.03)
    assert np.mean(runs) == pytest.approx(6.0, rel=0.1)


def test_oracle_table_interpolates_between_measured_cells_and_latency_delays():
    from services.runtime.config import replace
    from sim.camera import TargetView
    from sim.oracle import CALIBRATION, MissTable, OracleDetector, OracleParams

    table = MissTable(CALIBRATION)
    cells = {(c["fog"], c["turbidity"], c["distance_m"][0]): c for c in CALIBRATION["cells"]}
    a, b = cells[(False, 0.0, 5.0)], cells[(False, 0.0, 7.0)]
    mid = table.lookup(False, 0.0, 7.0)  # halfway between the centres 6 m and 8 m
    assert mid[0] == pytest.approx((a["miss_rate"] + b["miss_rate"]) / 2)
    assert mid[1] == pytest.approx((a["mean_confidence"] + b["mean_confidence"]) / 2)
    det = OracleDetector(replace(OracleParams(), latency_frames=2, false_positive_rate=0.0,
                                 miss_rate_scale=0.0), 320, 240, seed=1)
    views = [TargetView((100.0 + 10 * k, 100.0, 140.0 + 10 * k, 140.0), 3.0, 0.7, False) for k in range(5)]
    out = [det.detect(v) for v in views]
    assert out[0] == [] and out[1] == []
    assert out[2][0][0] == pytest.approx(100.0, abs=8.0) and out[4][0][0] == pytest.approx(120.0, abs=8.0)


def test_oracle_reads_another_calibration_table_and_refuses_a_bad_one_in_one_line(tmp_path):
    """OracleParams.calibration_file (study 3's weakness table): a hand-made table, fogged views missed 60% of
    the time and seen at confidence 0.3, clear ones never missed at 0.5, is what the oracle draws from; a
    missing or malformed file is a CalibrationFileError naming the file."""
    import json

    from services.runtime.config import replace
    from sim.camera import TargetView
    from sim.oracle import CalibrationFileError, OracleDetector, OracleParams

    cells = [{"fog": fog, "turbidity": 0.0, "distance_m": [lo, hi], "miss_rate": 0.6 if fog else 0.0,
              "mean_confidence": 0.3 if fog else 0.5} for fog in (False, True) for lo, hi in ((2.5, 3.5), (3.5, 5.0))]
    path = tmp_path / "weak.json"
    path.write_text(json.dumps({"distance_edges_m": [2.5, 3.5, 5.0], "turbidities": [0.0], "cells": cells}))
    params = replace(OracleParams(), calibration_file=str(path), false_positive_rate=0.0, confidence_noise=0.0)
    det = OracleDetector(params, 320, 240, seed=1)
    box = (100.0, 100.0, 140.0, 140.0)
    assert det.miss_probability(TargetView(box, 3.0, 0.7, True)) == pytest.approx(0.6)
    assert det.miss_probability(TargetView(box, 3.0, 0.7, False)) == 0.0
    clear = [det.detect(TargetView(box, 4.0, 0.7, False)) for _ in range(200)]
    assert all(len(d) == 1 and d[0][4] == pytest.approx(0.5) for d in clear)
    fog = [det.detect(TargetView(box, 4.0, 0.7, True)) for _ in range(4000)]
    assert np.mean([not d for d in fog]) == pytest.approx(0.6, abs=0.05)  # bursts: a loose tolerance
    assert {round(d[0][4], 6) for d in fog if d} == {0.3}
    (tmp_path / "bad.json").write_text("{not json")
    for bad in (tmp_path / "none.json", tmp_path / "bad.json"):
        with pytest.raises(CalibrationFileError, match=str(bad.name)) as err:
            OracleDetector(replace(OracleParams(), calibration_file=str(bad)), 320, 240, seed=1)
        assert "\n" not in str(err.value)


def test_a_banded_table_is_interpolated_in_the_box_centres_distance_from_the_line_and_the_batch_agrees():
    """A table measured per |x_c| band (study 3's centre bands): fog miss rate 0.1 in the band 0-0.2 (centre 0.1),
    0.7 in 0.2-1.0 (centre 0.6); at |x_c| 0.35, a quarter of the way from 0.1 to 0.6, 0.1 + 0.6 / 2 = 0.4; clamped
    at 0.1 nearer the line, 0.7 further out; the clear half never missed. OracleBatch looks the same up per view."""
    from sim.camera import TargetView, TargetViews
    from sim.oracle import MissTable, OracleBatch, OracleDetector, OracleParams, x_c_of

    cells = [{"fog": fog, "turbidity": 0.0, "distance_m": [2.5, 5.0], "abs_x_c": band,
              "miss_rate": (0.1 if band[0] == 0.0 else 0.7) if fog else 0.0, "mean_confidence": 0.8}
             for fog in (False, True) for band in ([0.0, 0.2], [0.2, 1.0])]
    table = MissTable({"distance_edges_m": [2.5, 5.0], "turbidities": [0.0], "abs_x_c_edges": [0.0, 0.2, 1.0],
                       "cells": cells})
    assert table.lookup(True, 0.0, 3.0, 0.35)[0] == pytest.approx(0.1 + 0.6 * (0.35 - 0.1) / 0.5)
    assert [table.lookup(True, 0.0, 3.0, x)[0] for x in (0.0, 0.1, 0.6, 0.95)] == pytest.approx([0.1, 0.1, 0.7, 0.7])
    assert table.lookup(False, 0.0, 3.0, 0.35)[0] == 0.0
    width = 320
    boxes = np.array([[150.0, 100, 170, 140], [80, 100, 120, 140], [0, 100, 20, 140]])  # x_c 0, -0.375, -0.9375
    assert x_c_of(boxes, width) == pytest.approx([0.0, -0.375, -0.9375])
    params = OracleParams()
    lone = [OracleDetector(params, width, 240, seed=7, table=table).miss_probability(TargetView(tuple(b), 3.0, 0.7, True))
            for b in boxes]
    assert lone == pytest.approx([0.1, 0.1 + 0.6 * 0.275 / 0.5, 0.7])
    seeds = [7, 8, 9]
    batch = OracleBatch(params, width, 240, seeds=seeds, table=table)
    alone = [OracleDetector(params, width, 240, seed=s, table=table) for s in seeds]
    views = TargetViews(box=boxes, has_box=np.ones(3, bool), distance_m=np.full(3, 3.0), visibility=np.full(3, 0.7),
                        in_fog=np.ones(3, bool))
    for _ in range(300):  # the same draws frame by frame, so the same miss probability per view
        assert batch.detect(views) == [d.detect(TargetView(tuple(b), 3.0, 0.7, True)) for d, b in zip(alone, boxes)]


def test_oracle_latency_is_the_detectors_processing_delay_in_whole_frames():
    from sim.oracle import CNN_LATENCY_S, OracleParams, latency_frames_for

    # the CNN's measured 8.4 ms is a fifth of a 40 ms frame: nearer 0 frames than 1; a Jetson YOLOv5s
    # (23-34 ms) rounds to 1; the default is the CNN's
    assert ch.FRAME_RATE_HZ == 25.0 and CNN_LATENCY_S == pytest.approx(0.0084)
    assert OracleParams().latency_frames == latency_frames_for(CNN_LATENCY_S) == 0
    assert [latency_frames_for(s) for s in (0.019, 0.023, 0.034, 0.061)] == [0, 1, 1, 2]


def test_reset_keeps_frame_numbers_and_time_growing():
    core = SimCore()
    for _ in range(10):
        core.outputs()
        core.advance()
    before = core.outputs()[ch.SIM_TICK]
    core.reset(seed=5, scenario="circle")
    after = core.outputs()[ch.SIM_TICK]
    assert after.frame_seq == before.frame_seq + 1
    assert after.utime == before.utime + 40_000
    assert core.scenario == "circle" and core.seed == 5


def test_random_diver_turns_back_at_the_bound_without_jumps():
    """A diver crossing the bound turns back toward the centre at no more than the largest turn rate (no
    instant about-turn, which no tracker could follow), and stays near the bounded square."""
    params = DiverParams(bound_xy_m=10.0)
    d = Diver("random", seed=100, params=params)
    max_turn, max_r, crossings, was_out = 0.0, 0.0, 0, False
    for _ in range(25 * 600):
        yaw = d.yaw
        d.step(0.04)
        max_turn = max(max_turn, abs(math.remainder(d.yaw - yaw, math.tau)))
        r = math.hypot(d.position[0], d.position[1])
        max_r = max(max_r, r)
        crossings += (r > 10.0) and not was_out
        was_out = r > 10.0
    assert crossings >= 3  # the bound was met and turned back from, repeatedly
    assert max_turn <= params.turn_rate_max_rad_s * 0.04 + 1e-12
    assert max_r < 10.0 + 2 * 0.8 / params.turn_rate_max_rad_s + 0.5  # about the U-turn's diameter beyond it


def test_random_diver_stays_in_the_6_to_12_m_band_and_redraws_every_5_s():
    d = Diver("random", seed=7, start_m=(3.0, 0.0, -9.0))
    depths, velocities = [], []
    for _ in range(25 * 300):
        d.step(0.04)
        depths.append(-d.position[2])
        velocities.append(tuple(d.velocity_body))
    assert 5.5 <= min(depths) and max(depths) <= 12.5
    assert min(depths) < 6.3 and max(depths) > 11.7  # it did reach both edges and turned back
    changes = [k for k in range(1, len(velocities)) if velocities[k][:2] != velocities[k - 1][:2]]
    assert np.diff(changes).min() == 125  # 5 s at 25 Hz between redraws
    assert all(0.5 <= v[0] <= 0.775 and abs(v[1]) <= 0.35 and abs(v[2]) <= 0.35 for v in velocities)


def test_swimming_diver_bobs_with_its_fin_kicks():
    params = DiverParams()
    d = Diver("straight", seed=0, params=params, start_m=(3.0, 0.0, -9.0))
    z = []
    for _ in range(100):  # 4 s
        d.step(0.04)
        z.append(d.pose.position_m[2] - d.position[2])
    assert max(z) == pytest.approx(params.bob_amplitude_m, rel=0.05)
    assert min(z) == pytest.approx(-params.bob_amplitude_m, rel=0.05)
    ups = sum(1 for k in range(1, len(z)) if z[k - 1] < 0 <= z[k])
    assert ups == pytest.approx(4 * params.bob_frequency_hz, abs=1)
    still = Diver("static", seed=0, params=params, start_m=(3.0, 0.0, -9.0))
    still.step(0.04)
    assert still.pose.position_m[2] == -9.0  # a diver who does not swim does not kick
