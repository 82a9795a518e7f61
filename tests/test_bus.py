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
