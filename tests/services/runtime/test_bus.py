"""The bus shell on memq://: typed publish, decode errors and non-finite values counted and dropped."""
import math

import pytest

import aquatrack
from services.runtime import channels as ch
from services.runtime.bus import Bus, resolve_url
from services.runtime.errors import InputError


def drain(bus):
    while bus.handle(0.0):
        pass


def rate_msg(yaw=0.1):
    msg = aquatrack.rate_cmd_t()
    msg.utime, msg.yaw_rate_rad_s, msg.valid = 5, yaw, True
    return msg


def test_typed_round_trip_and_counters():
    bus = Bus("memq://")
    got = []
    bus.subscribe(ch.PID_RATE, got.append)
    bus.publish(ch.PID_RATE, rate_msg(0.25))
    drain(bus)
    assert [m.yaw_rate_rad_s for m in got] == [0.25]
    assert (bus.counters.received, bus.counters.published) == (1, 1)


def test_publish_rejects_wrong_type():
    bus = Bus("memq://")
    with pytest.raises(TypeError, match="PID_RATE carries rate_cmd_t"):
        bus.publish(ch.PID_RATE, aquatrack.speed_cmd_t())


def test_garbage_wrong_type_and_truncated_are_decode_errors():
    bus = Bus("memq://")
    got = []
    bus.subscribe(ch.PID_RATE, got.append)
    good = rate_msg().encode()
    bus.lcm.publish(ch.PID_RATE, b"\x00\x01garbage")
    bus.lcm.publish(ch.PID_RATE, good[: len(good) // 2])
    bus.lcm.publish(ch.PID_RATE, aquatrack.speed_cmd_t().encode())
    bus.lcm.publish(ch.PID_RATE, good)
    drain(bus)
    assert bus.counters.decode_errors == 3
    assert len(got) == 1 and bus.counters.received == 1


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_scalars_and_nested_arrays_are_dropped(bad):
    bus = Bus("memq://")
    got = []
    bus.subscribe(ch.PID_RATE, got.append)
    bus.subscribe(ch.TRACKS, got.append)
    bus.publish(ch.PID_RATE, rate_msg(bad))
    tracks = aquatrack.track_list_t()
    t = aquatrack.track_t()
    t.state, t.rate = [0.0, 0.0, bad, 1.0, 1.0], [0.0] * 5
    tracks.tracks, tracks.num_tracks = [t], 1
    bus.publish(ch.TRACKS, tracks)
    drain(bus)
    assert got == [] and bus.counters.dropped == 2


def test_handler_input_error_counts_as_dropped():
    bus = Bus("memq://")

    def handler(msg):
        raise InputError("box inverted")

    bus.subscribe(ch.PID_RATE, handler)
    bus.publish(ch.PID_RATE, rate_msg())
    drain(bus)
    assert (bus.counters.dropped, bus.counters.received) == (1, 0)


def test_url_resolution(monkeypatch):
    monkeypatch.delenv("LCM_DEFAULT_URL", raising=False)
    assert "ttl=0" in resolve_url(None)
    monkeypatch.setenv("LCM_DEFAULT_URL", "udpm://239.255.76.67:7000?ttl=0")
    assert resolve_url(None) == "udpm://239.255.76.67:7000?ttl=0&recv_buf_size=8388608"
    assert resolve_url("memq://") == "memq://"


def test_unknown_channel_lists_known():
    with pytest.raises(KeyError, match="known: .*TRACKS"):
        Bus("memq://").subscribe("NOPE", print)


def test_out_of_range_values_and_unknown_enums_are_dropped_in_range_ones_delivered():
    """Random bodies behind a valid type header decode into numbers; the documented ranges catch them."""
    from services.runtime import channels
    from tests.helpers import tracks_msg

    bus = Bus("memq://")
    got = []
    bus.subscribe(channels.ROBOT_CMD, got.append)
    bus.subscribe(channels.TRACKS, got.append)
    bus.subscribe(channels.SIM_CONTROL, got.append)
    good = aquatrack.robot_cmd_t()
    good.utime, good.yaw_rate_rad_s, good.speed_m_s = 1000, 0.4, 0.6
    forged_rate = aquatrack.robot_cmd_t()
    forged_rate.utime, forged_rate.yaw_rate_rad_s = 1000, 3.7e21  # finite, absurd
    forged_source = aquatrack.robot_cmd_t()
    forged_source.utime, forged_source.source = 1000, 77
    tracks = tracks_msg(3, xc=0.2)
    far = tracks_msg(4, xc=0.2)
    far.target_state = [3.7e7, 0.0, 0.03, 1.0, 0.9]  # x_c no filter produces: decoded garbage
    control = aquatrack.sim_control_t()
    control.utime, control.command = 1000, 42
    for i, (chan, msg) in enumerate(((channels.ROBOT_CMD, good), (channels.ROBOT_CMD, forged_rate),
                      (channels.ROBOT_CMD, forged_source), (channels.TRACKS, tracks), (channels.TRACKS, far),
                      (channels.SIM_CONTROL, control))):
        if hasattr(msg, "sender_seq"):  # one sender whose sequence moves forward: only the ranges decide here
            msg.sender_seq = i
        bus.lcm.publish(chan, msg.encode())
    while bus.handle(0.0):
        pass
    assert [type(m).__name__ for m in got] == ["robot_cmd_t", "track_list_t"]
    assert got[0].yaw_rate_rad_s == pytest.approx(0.4) and got[1].frame_seq == 3
    assert bus.counters.dropped == 4 and bus.counters.received == 2
