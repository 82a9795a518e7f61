"""SORT: a hand-worked classic example, the published counters and association, a detection gap in the
paper's mode, filterpy equivalence, and the published SORT's output on MOT15."""
import numpy as np
import pytest

from services.detector.sort import Sort, SortConfig, box_of
from tests.conftest import ROOT

CLASSIC = SortConfig(classic=True, max_age=1, min_hits=3, iou_threshold=0.3)


def scalar_cv_filter(z_seq, p0_pos, p0_vel, q_pos, q_vel, r):
    """Hand-worked 1-D constant-velocity Kalman filter (position, velocity), started at z_seq[0]
    with zero velocity: returns the posterior position after each later measurement."""
    x, v = z_seq[0], 0.0
    p00, p01, p11 = p0_pos, 0.0, p0_vel
    out = []
    for z in z_seq[1:]:
        # predict: x += v; P = F P F' + Q with F = [[1, 1], [0, 1]]
        x = x + v
        p00, p01, p11 = p00 + 2 * p01 + p11 + q_pos, p01 + p11, p11 + q_vel
        # update with H = [1, 0]
        s = p00 + r
        k0, k1 = p00 / s, p01 / s
        resid = z - x
        x, v = x + k0 * resid, v + k1 * resid
        p00, p01, p11 = (1 - k0) * p00, (1 - k0) * p01, p11 - k1 * p01
        out.append(x)
    return out


def test_classic_three_frame_example_by_hand():
    tracker = Sort(CLASSIC)
    a1, b1 = [100, 100, 140, 180, 0.9], [300, 50, 320, 90, 0.8]
    f1 = tracker.update(np.array([a1, b1]))
    assert [(t.id, tuple(np.round(box_of(t.x), 9))) for t in f1] == [(1, (100, 100, 140, 180)), (2, (300, 50, 320, 90))]
    # frame 2: A moved 4 px right; B missing (not reported: not matched this frame, but kept: max_age 1)
    f2 = tracker.update(np.array([[104, 100, 144, 180, 0.9]]))
    u2 = scalar_cv_filter([120, 124], 10, 1e4, 1, 0.01, 1)[-1]
    assert u2 == pytest.approx(120 + 4 * 10011 / 10012)
    assert [t.id for t in f2] == [1]
    np.testing.assert_allclose(box_of(f2[0].x), [u2 - 20, 100, u2 + 20, 180], atol=1e-9)
    # frame 3: A again 4 px right; B still missing -> its track dies; C is new -> id 3 (frame 3 <= min_hits)
    f3 = tracker.update(np.array([[108, 100, 148, 180, 0.9], [10, 10, 30, 40, 0.7]]))
    u3 = scalar_cv_filter([120, 124, 128], 10, 1e4, 1, 0.01, 1)[-1]
    assert [t.id for t in f3] == [1, 3]
    np.testing.assert_allclose(box_of(f3[0].x), [u3 - 20, 100, u3 + 20, 180], atol=1e-9)
    np.testing.assert_allclose(box_of(f3[1].x), [10, 10, 30, 40], atol=1e-9)
    assert sorted(t.id for t in tracker.tracks) == [1, 3]
    # frame 4: C's hit streak is 2 < min_hits and the frame is past min_hits: only A is reported
    f4 = tracker.update(np.array([[112, 100, 152, 180, 0.9], [10, 10, 30, 40, 0.7]]))
    assert [t.id for t in f4] == [1]


def test_paper_mode_holds_one_id_through_a_ten_frame_gap():
    tracker = Sort(SortConfig())
    rng = np.random.default_rng(0)
    ids, errors = set(), {}
    for k in range(70):
        u, v = 60 + 2.5 * k, 100 + 0.8 * k
        truth = np.array([u - 20, v - 15, u + 20, v + 15])
        gap = 30 <= k < 40
        dets = np.empty((0, 5)) if gap else np.array([[*(truth + rng.normal(0, 0.7, 4)), 0.9]])
        reported = tracker.update(dets)
        if k >= 3:
            assert len(reported) == 1
            ids.add(reported[0].id)
            errors[k] = np.abs(box_of(reported[0].x)[:2] + box_of(reported[0].x)[2:] - truth[:2] - truth[2:]).max() / 2
        if gap and k > 30:
            assert reported[0].time_since_update == k - 29
    assert ids == {1}
    assert max(errors[k] for k in range(42, 70)) < 3.0  # back within 3 px of the truth after the gap
    assert errors[39] < 6.0  # the prediction alone carried it through the gap


@pytest.mark.parametrize("classic", [False, True])
def test_block_filter_equals_filterpy_kalman_filter(classic):
    """The per-quantity 2-state filters give filterpy's KalmanFilter state and covariance exactly."""
    from filterpy.kalman import KalmanFilter

    from services.detector.sort import BoxModel, KalmanTrack

    m = BoxModel(classic)
    rng = np.random.default_rng(1)
    z0 = rng.normal(size=m.dim_z) + np.array([100, 100, 400, 1, 0.5][:m.dim_z])
    trk = KalmanTrack(1, z0.tolist(), m, 0.9)
    kf = KalmanFilter(dim_x=m.dim_x, dim_z=m.dim_z)
    kf.F, kf.H, kf.R, kf.Q, kf.P = m.F, m.H, m.R, m.Q, m.P0.copy()
    kf.x[:m.dim_z, 0] = z0
    for step in range(30):
        trk.predict(m)
        kf.predict()
        if step % 4 != 3:  # some frames without a measurement
            z = kf.x[:m.dim_z, 0] + rng.normal(size=m.dim_z)
            trk.update(z.tolist(), m, 0.9)
            kf.update(z)
        np.testing.assert_allclose(trk.state, kf.x[:, 0], rtol=1e-10, atol=1e-9)
        n, r = m.dim_z, m.n_rate
        np.testing.assert_allclose(trk.p00, np.diag(kf.P)[:n], rtol=1e-9)
        np.testing.assert_allclose(trk.p01, [kf.P[i, n + i] for i in range(r)], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(trk.p11, np.diag(kf.P)[n:], rtol=1e-9)
        off_block = kf.P.copy()
        for i in range(n):
            off_block[i, i] = 0
        for i in range(r):
            off_block[i, n + i] = off_block[n + i, i] = off_block[n + i, n + i] = 0
        assert np.abs(off_block).max() < 1e-12  # the covariance really stays block-diagonal


def test_mot_tool_prints_motchallenge_lines(tmp_path):
    import subprocess
    import sys

    from tests.conftest import ROOT
    det = tmp_path / "det.txt"
    det.write_text("1,-1,10,20,30,40,0.9,-1,-1,-1\n2,-1,12,20,30,40,0.9,-1,-1,-1\n")
    out = subprocess.run([sys.executable, "-m", "research.detector.mot", str(det), "--classic"], cwd=ROOT,
                         capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == "1,1,10.00,20.00,30.00,40.00,1,-1,-1,-1"
    assert out[1].startswith("2,1,12.00,20.00,30.00,40.00") and len(out) == 2


MOT15 = sorted(p for p in (ROOT.parent / "shared" / "data" / "mot15-det").glob("*.txt"))


def need_mot15():
    if len(MOT15) != 11:
        pytest.skip("shared MOT15 detections not present")


def test_classic_sort_equals_the_per_track_published_reference_on_all_mot15_files():
    """Boxes to 1e-6 and a one-to-one id renaming, frame by frame, on all 11 sequences."""
    from research.detector.mot import CLASSIC_DEFAULTS, load_detections
    from tests.benchmarks.reference_sort import PerTrackSort

    need_mot15()
    cfg = SortConfig(classic=True, **CLASSIC_DEFAULTS)
    for path in MOT15:
        dets = load_detections(path)
        ours, ref = Sort(cfg), PerTrackSort(cfg)
        renaming: dict[int, int] = {}
        for frame in range(1, max(dets) + 1):
            d = dets.get(frame, np.empty((0, 5)))
            a = sorted((tuple(box_of(t.x)), t.id) for t in ours.update(d))
            b = sorted((tuple(box), i) for i, box in ref.update(d))
            assert len(a) == len(b), (path.stem, frame)
            if a:
                np.testing.assert_allclose([bx for bx, _ in a], [bx for bx, _ in b], rtol=0, atol=1e-6)
            for (_, ida), (_, idb) in zip(a, b):
                assert renaming.setdefault(ida, idb) == idb, (path.stem, frame)
        assert len(set(renaming.values())) == len(renaming), path.stem


def test_mot_tool_classic_output_is_the_published_sorts_on_all_mot15_files():
    """Against the published implementation's own output (row counts and an id-blind digest of its
    MOTChallenge lines, made by running abewley/sort's sort.py: tests/sort_digest.py)."""
    import json
    import subprocess
    import sys

    from tests.sort_digest import REFERENCE, canonical_digest

    need_mot15()
    published = json.loads(REFERENCE.read_text())
    assert sorted(published) == [p.stem for p in MOT15]
    for path in MOT15:
        lines = subprocess.run([sys.executable, "-m", "research.detector.mot", str(path), "--classic"], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.splitlines()
        assert len(lines) == published[path.stem]["rows"], path.stem
        assert canonical_digest(lines) == published[path.stem]["sha256"], path.stem


def test_classic_track_is_not_reported_before_its_third_match_after_the_start():
    """The published counters: a track born in frame 3 (hits 0) is reported in frame 3 (start rule),
    not in frames 4 and 5 (hit_streak 1, 2), and again from frame 6 (hit_streak 3)."""
    tracker = Sort(CLASSIC)
    a, late = [100, 100, 140, 180, 0.9], [300, 50, 320, 90, 0.8]
    shown = []
    for frame in range(1, 8):
        dets = [a] + ([late] if frame >= 3 else [])
        shown.append(sorted(t.id for t in tracker.update(np.array(dets))))
    assert shown == [[1], [1], [1, 2], [1], [1], [1, 2], [1, 2]]


def test_association_shortcut_needs_one_candidate_and_keeps_a_pair_at_the_threshold():
    from services.detector.sort import associate

    # one candidate per row and column: taken as is, even where Hungarian would pair otherwise
    dets = [[0, 0, 10, 10], [20, 0, 30, 10]]
    trks = [[21, 0, 31, 10], [1, 0, 11, 10]]
    assert associate(dets, trks, 0.3) == ([(0, 1), (1, 0)], [], [])
    # no candidate above the threshold: Hungarian runs, and a pair exactly at the threshold is kept
    a, b = [0, 0, 10, 10], [0, 0, 10, 3]   # IoU 30 / 100 = 0.3
    assert associate([a], [b], 0.3) == ([(0, 0)], [], [])
    # a rejected pair puts its detection after the never-paired ones (the birth order of new tracks):
    # det 0 has two candidates (Hungarian); it pairs det 1 with track 1 (IoU 0.11, rejected), det 2 with none
    dets = [[0, 0, 10, 10], [8, 1, 18, 10], [50, 50, 60, 60]]
    trks = [[0, 0, 10, 10], [0, 1, 10, 10]]
    assert associate(dets, trks, 0.3) == ([(0, 0)], [2, 1], [1])
