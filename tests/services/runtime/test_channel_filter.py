"""The kernel channel filter of the udpm Bus (services/runtime/channel_filter.py), on a real udpm socket
inside the isolated bus: what the Bus did not subscribe to never reaches LCM in its process; what it
did (short or long names, empty payloads, fragmented images) does; a raw subscription turns it off."""
import time

import lcm
import numpy as np

from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.runtime.messages import image_message
from tests.helpers import valid_message


def sent_now(msg):
    """``msg`` with the sender_seq a sender stamps now (its send time, services/runtime/senders.py)."""
    msg.sender_seq = time.time_ns() // 1000
    return msg


def pump(bus: Bus, rounds: int = 15) -> None:
    for _ in range(rounds):
        bus.handle(0.02)


def test_unsubscribed_channels_are_dropped_before_lcm_subscribed_ones_pass(udpm_url):
    bus, sender = Bus(udpm_url), lcm.LCM(udpm_url)
    got = []
    bus.subscribe(ch.TRACKS, lambda m: got.append(("TRACKS", m.frame_seq)))
    bus.subscribe(ch.DEPTH, lambda m: got.append(("DEPTH", m.utime)))
    bypass = []  # LCM-level subscriptions the Bus does not know of: they see only what the filter passes
    for name in (ch.PID_RATE, "TRACKSX", "TRACK", ch.TRACKS):
        bus.lcm.subscribe(name, lambda c, d: bypass.append(c))
    pump(bus, 2)  # the filter is attached at the first wait
    sender.publish(ch.TRACKS, valid_message(ch.TRACKS, 1).encode())
    sender.publish(ch.PID_RATE, valid_message(ch.PID_RATE, 1).encode())
    sender.publish("TRACKSX", b"\x00" * 8)  # longer than a subscribed name, and shorter
    sender.publish("TRACK", b"\x00" * 8)
    sender.publish(ch.DEPTH, b"")  # the shortest packet of a short name: passes, fails to decode
    pump(bus)
    assert got == [("TRACKS", 1)]
    assert sorted(bypass) == [ch.TRACKS]
    assert bus.counters.decode_errors == 1  # the empty DEPTH packet reached the Bus
    bus.subscribe(ch.PID_RATE, lambda m: got.append(("PID_RATE", m.frame_seq)))
    sender.publish(ch.PID_RATE, sent_now(valid_message(ch.PID_RATE, 2)).encode())
    pump(bus)
    assert ("PID_RATE", 2) in got and ch.PID_RATE in bypass  # re-attached with the new channel


def test_fragmented_image_passes(udpm_url):
    bus, sender = Bus(udpm_url), lcm.LCM(udpm_url)
    sizes = []
    bus.subscribe(ch.CAMERA_IMAGE, lambda m: sizes.append(len(m.data)))
    pump(bus, 2)
    rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
    sender.publish(ch.CAMERA_IMAGE, image_message(rgb, 1, 0).encode())  # 230 kB: LCM fragments it
    pump(bus)
    assert sizes == [320 * 240 * 3]


def test_raw_subscription_sees_every_channel(udpm_url):
    bus, sender = Bus(udpm_url), lcm.LCM(udpm_url)
    bus.subscribe(ch.TRACKS, lambda m: None)
    pump(bus, 2)
    seen = []
    bus.subscribe_raw(".*", lambda c, d: seen.append(c))
    pump(bus, 2)
    sender.publish(ch.PID_RATE, valid_message(ch.PID_RATE, 1).encode())
    sender.publish("ANY_OTHER", b"x")
    pump(bus)
    assert ch.PID_RATE in seen and "ANY_OTHER" in seen
