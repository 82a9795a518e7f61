"""The spiral search against hand-worked values."""

from services.spiral.core import SpiralConfig, SpiralCore
from tests.helpers import tracks_msg


def run_spiral(core, first_frame, frames, lost_from):
    out = []
    for k in range(first_frame, first_frame + frames):
        lost = k >= lost_from
        msg = tracks_msg(k, xc=-0.7, yc=0.3, lost=lost)
        out.append(core.step(msg))
    return out


def segments_of(cmds):
    """(axis, sign, frames) runs of the valid commands."""
    runs = []
    for c in cmds:
        if not c.valid:
            continue
        key = ("yaw", 1 if c.yaw_rate_rad_s > 0 else -1) if c.yaw_rate_rad_s else ("pitch", 1 if c.pitch_rate_rad_s > 0 else -1)
        if runs and runs[-1][:2] == key:
            runs[-1] = (*key, runs[-1][2] + 1)
        else:
            runs.append((*key, 1))
    return runs


def test_spiral_turns_first_toward_last_seen_side_and_doubles():
    core = SpiralCore(SpiralConfig(first_duration_s=0.4))
    cmds = run_spiral(core, 0, 10 + 25 * 7, lost_from=10)
    runs = segments_of(cmds)
    # last seen left (x_c < 0) and below (y_c > 0): yaw left (-), pitch down (+), then the other way, doubled
    assert runs[:6] == [("yaw", -1, 10), ("pitch", 1, 10), ("yaw", 1, 20), ("pitch", -1, 20), ("yaw", -1, 40),
                        ("pitch", 1, 40)]
    assert all(not c.valid for c in cmds[:10])


def test_spiral_resets_when_reacquired():
    core = SpiralCore(SpiralConfig(first_duration_s=0.4))
    run_spiral(core, 0, 40, lost_from=5)   # searching, well into the second segment
    again = run_spiral(core, 40, 30, lost_from=45)  # seen at frames 40-44, lost again
    assert segments_of(again)[0] == ("yaw", -1, 10)


def test_spiral_starts_afresh_when_time_goes_back():
    """A restarted camera or simulator numbers frames and time from 0 again: the search must not wait
    for the old segment's end (seconds ahead) but start over at the first segment."""
    core = SpiralCore(SpiralConfig(first_duration_s=0.4))
    run_spiral(core, 0, 200, lost_from=5)  # deep into the search: long segments
    again = run_spiral(core, 0, 30, lost_from=0)
    assert segments_of(again)[:2] == [("yaw", -1, 10), ("pitch", 1, 10)]


def test_spiral_survives_a_forged_far_future_utime_at_once():
    """A TRACKS message with a utime decades ahead: no overflow, no walk over millions of segments; the
    search starts afresh there and goes on from it."""
    import time

    from services.spiral.core import SpiralConfig, SpiralCore
    from tests.helpers import tracks_msg

    core = SpiralCore(SpiralConfig())
    core.step(tracks_msg(0, xc=0.3))
    for k in range(1, 30):
        core.step(tracks_msg(k, lost=True))
    later = tracks_msg(30, lost=True)
    later.utime = 3 * 10**15  # about 95 years later
    t0 = time.perf_counter()
    cmd = core.step(later)
    assert time.perf_counter() - t0 < 0.01
    assert cmd.valid and cmd.yaw_rate_rad_s == SpiralConfig().yaw_rate_rad_s  # a fresh search: first segment
    after = tracks_msg(31, lost=True)
    after.utime = later.utime + 40_000
    assert core.step(after).valid
