"""The trial metrics' counting rules by hand, on floats and on arrays (TrialMetrics and the batched engine's
BatchMetrics both count with them; their equality on whole trials: tests/research/engine/test_control.py)."""
import numpy as np

from services.launcher.metrics import HIST_BINS, TrialMetrics, lost_run_after, newly_ended, x_bin
from tests.helpers import tracks_msg


def test_the_counting_rules_by_hand_on_floats_and_arrays():
    assert [lost_run_after(lost, 4) for lost in (True, False)] == [5, 0]
    assert lost_run_after(np.array([True, False]), np.array([4, 4])).tolist() == [5, 0]
    # lost 251 frames in a row ends a trial at the 250-frame limit, once
    assert [newly_ended(run, 250, ended) for run, ended in ((250, False), (251, False), (251, True))] == [False, True, False]
    assert newly_ended(np.array([250, 251, 251]), 250, np.array([False, False, True])).tolist() == [False, True, False]
    # 40 bins of width 0.05 over [-1, 1]: -1 is bin 0, -0.975 bin 0, 0 bin 20, 1 the last (closed), outside -1
    cases = {-1.0: 0, -0.975: 0, -0.95: 1, 0.0: 20, 0.999: 39, 1.0: 39, 1.0001: -1, -1.5: -1, float("nan"): -1}
    assert {xc: int(x_bin(xc)) for xc in cases} == cases
    assert x_bin(np.array(list(cases))).tolist() == list(cases.values())
    assert HIST_BINS == 40


def test_a_trial_lost_for_good_by_hand():
    m = TrialMetrics(lost_limit_frames=3)
    frames = [tracks_msg(0, xc=0.0), tracks_msg(1, xc=0.5)] + [tracks_msg(2 + i, lost=True) for i in range(5)]
    for msg in frames:
        m.on_tracks(msg)
    s = m.summary()
    # lost from frame 3 on; more than 3 in a row at frame 6: the trial's tracking length is the 2 frames before
    assert s["tracking_length"] == 2 and s["lost_beyond_recovery"] and s["visible_frames"] == 2
    assert s["target_x_mean"] == 0.25 and s["target_x_hist"][20] == 1 and s["target_x_hist"][30] == 1
    assert s["tracking_length_by_lost_limit"] == {"20": 2} and s["lost_by_lost_limit"] == {"20": False}
