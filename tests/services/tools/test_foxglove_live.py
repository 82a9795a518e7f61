"""services.tools.foxglove_live with a plain websockets client (Foxglove's WebSocket protocol v1): its messages
are the MCAP export's JSON at the same frame, it offers no client publish, it holds an LCM subscription only
while a client wants the channel, and it sends at most --max-rate-hz per channel with the latest winning."""
from __future__ import annotations

import json
import struct
import threading
import time

import lcm
import pytest
from websockets.sync.client import connect

from services.runtime import channels as ch
from services.runtime.bus import Bus
from services.tools.foxglove_live import serve
from services.tools.to_mcap import convert
from tests.replay.harness import LOGS
from tests.services.tools.test_to_mcap import read_mcap

PROTOCOL = "foxglove.sdk.v1"  # foxglove-sdk 0.30 speaks this subprotocol (the Foxglove app offers it)


@pytest.fixture
def live(udpm_url):
    """The server on a free port in a thread of its own; yields (port, its LiveBus, a publishing Bus)."""
    stop, started = threading.Event(), {}
    ready = threading.Event()

    def on_ready(server, state):
        started.update(port=server.port, live=state)
        ready.set()

    thread = threading.Thread(target=serve, args=(Bus(udpm_url), "127.0.0.1", 0, 30.0, stop, on_ready), daemon=True)
    thread.start()
    assert ready.wait(20)
    yield started["port"], started["live"], Bus(udpm_url)
    stop.set()
    thread.join(10)


def tracks_of_log():
    return [ch.CHANNELS[ch.TRACKS].msg_type.decode(e.data) for e in lcm.EventLog(str(LOGS / "sim_oracle.lcmlog"), "r")
            if e.channel == ch.TRACKS]


def handshake(ws):
    info = json.loads(ws.recv(timeout=10))
    assert info["op"] == "serverInfo"
    channels = {}
    while len(channels) < len(ch.CHANNELS):
        msg = json.loads(ws.recv(timeout=10))
        if msg["op"] == "advertise":
            channels.update({c["topic"] + "|" + c["schemaName"]: c["id"] for c in msg["channels"]})
    return info, channels


def receive(ws, until_s: float) -> list[tuple[int, bytes]]:
    out, t_end = [], time.monotonic() + until_s
    while time.monotonic() < t_end:
        try:
            frame = ws.recv(timeout=max(0.01, t_end - time.monotonic()))
        except TimeoutError:
            break
        if isinstance(frame, bytes) and frame[0] == 0x01:
            sub, _t = struct.unpack_from("<IQ", frame, 1)
            out.append((sub, frame[13:]))
    return out


def test_live_messages_are_the_mcap_exports_and_subscriptions_follow_the_clients(live, tmp_path):
    port, state, pub = live
    tracks = tracks_of_log()[:30]
    for msg in tracks[:5]:  # traffic with nobody watching: no LCM subscription
        pub.publish(ch.TRACKS, msg)
        time.sleep(0.04)
    assert state.subscriptions == {}
    convert(LOGS / "sim_oracle.lcmlog", tmp_path / "run.mcap")
    exported = {row["frame_seq"]: row for topic, _s, row in read_mcap(tmp_path / "run.mcap")[1] if topic == ch.TRACKS}
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL]) as ws:
        info, channels = handshake(ws)
        assert "clientPublish" not in info["capabilities"]
        assert "/camera/image|foxglove.CompressedImage" in channels and "/camera/image|foxglove.RawImage" in channels
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 1, "channelId": channels[f"{ch.TRACKS}|aquatrack.track_list_t"]},
            {"id": 2, "channelId": channels["/camera/target|foxglove.ImageAnnotations"]}]}))
        t_end = time.monotonic() + 5
        while ch.TRACKS not in state.subscriptions and time.monotonic() < t_end:
            time.sleep(0.02)
        assert set(state.subscriptions) == {ch.TRACKS}
        got = []
        for msg in tracks[5:]:
            pub.publish(ch.TRACKS, msg)
            got += receive(ws, 0.05)  # 20 Hz: under the rate limit, so every frame goes out
        got += receive(ws, 0.5)
    json_rows = [json.loads(data) for sub, data in got if sub == 1]
    assert len(json_rows) == len(tracks) - 5 and sum(sub == 2 for sub, _ in got) == len(tracks) - 5
    for row in json_rows:
        assert row == exported[row["frame_seq"]]  # the MCAP export's JSON of the same frame
    t_end = time.monotonic() + 5
    while state.subscriptions and time.monotonic() < t_end:
        time.sleep(0.02)
    assert state.subscriptions == {}  # the client left: so did the LCM subscription


def test_a_run_faster_than_real_time_is_rate_limited_latest_winning(live):
    port, state, pub = live
    tracks = tracks_of_log()
    with connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL]) as ws:
        _info, channels = handshake(ws)
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": 7, "channelId": channels[f"{ch.TRACKS}|aquatrack.track_list_t"]}]}))
        t_end = time.monotonic() + 5
        while ch.TRACKS not in state.subscriptions and time.monotonic() < t_end:
            time.sleep(0.02)
        t0 = time.monotonic()
        for msg in tracks:  # 500 frames/s: a lockstep run at 20 times real time
            pub.publish(ch.TRACKS, msg)
            time.sleep(0.002)
        spent = time.monotonic() - t0
        got = [json.loads(d) for _s, d in receive(ws, 1.0)]
    assert len(tracks) >= 100 and len(got) <= 30 * (spent + 1.0) + 2, (len(got), spent)
    assert got and got[-1]["frame_seq"] == tracks[-1].frame_seq  # the latest message is the one that went out
