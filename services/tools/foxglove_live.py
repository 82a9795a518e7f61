"""Serve the running bus on a Foxglove WebSocket: open Foxglove, Open connection, Foxglove WebSocket,
ws://localhost:8765, and watch the stack live.

    .venv/bin/python -m services.tools.foxglove_live [--port 8765] [--host 127.0.0.1] [--bus-key-file KEY]
    deploy/start-sim.sh --foxglove [PORT]        # the same, started with the run and reachable from the host

The topics, schemas and views are the MCAP export's (services/tools/to_mcap.py: every LCM channel as JSON with
its generated schema, and the Foxglove views /camera/image, /camera/detections, /camera/target, /robot/pose,
/tf), so a live session and a recorded run look the same. The server binds to localhost unless --host says
otherwise, never offers client publish (nothing a client sends reaches the bus), subscribes to an LCM channel
only while some client subscribes to a topic made from it, reads signed channels with the run's key, and sends
each channel at most --max-rate-hz times a second, the latest message winning, so a lockstep run faster than
real time does not flood the socket.
"""
from __future__ import annotations

import json
import logging
import signal
import sys
import threading
import time
from pathlib import Path

from services.runtime import channels as ch
from services.runtime.bus import Bus, BusKeyError, read_key
from services.runtime.cli import OneLineParser, run_tool
from services.tools.to_mcap import foxglove_views, json_schema, plain

VIEW_SOURCES = {"/camera/image": (ch.CAMERA_IMAGE,), "/camera/detections": (ch.DETECTIONS,),
                "/camera/target": (ch.TRACKS,), "/robot/pose": (ch.ROBOT_STATE,), "/tf": (ch.ROBOT_STATE, ch.CAMERA_IMAGE)}
"""Each Foxglove view topic -> the LCM channels it is made from (to_mcap.foxglove_views)."""
VIEW_SCHEMAS = (("/camera/image", "CompressedImage"), ("/camera/image", "RawImage"),
                ("/camera/detections", "ImageAnnotations"), ("/camera/target", "ImageAnnotations"),
                ("/robot/pose", "PoseInFrame"), ("/tf", "FrameTransform"))
"""Each view channel: (topic, Foxglove schema); /camera/image is CompressedImage for JPEG frames and RawImage
for rgb8 ones, as in the MCAP export (two channels of one topic)."""
log = logging.getLogger("aquatrack.foxglove_live")


def _proto_schema(name: str):
    import importlib

    import foxglove
    from mcap_protobuf.schema import build_file_descriptor_set

    cls = getattr(importlib.import_module(f"foxglove_schemas_protobuf.{name}_pb2"), name)
    return foxglove.Schema(name=f"foxglove.{name}", encoding="protobuf",
                           data=build_file_descriptor_set(cls).SerializeToString())


class LiveBus:
    """The bus side: LCM subscriptions that follow the clients' (reference counted per LCM channel, changed in
    the thread that handles the bus), the latest message per channel, and the rate-limited sending."""

    def __init__(self, bus: Bus, max_rate_hz: float):
        import foxglove

        self.bus, self.min_gap_s = bus, 1.0 / max_rate_hz
        self.channels = {name: foxglove.Channel(name, message_encoding="json",
                                                schema=foxglove.Schema(name=f"aquatrack.{spec.msg_type.__name__}",
                                                                       encoding="jsonschema",
                                                                       data=json.dumps(json_schema(spec.msg_type)).encode()))
                         for name, spec in ch.CHANNELS.items()}
        self.views = {(view, f"foxglove.{name}"): foxglove.Channel(view, message_encoding="protobuf",
                                                                   schema=_proto_schema(name))
                      for view, name in VIEW_SCHEMAS}
        self.wanted: dict[str, int] = {}
        """LCM channel -> clients' subscriptions that need it (written by the server's thread)."""
        self.subscriptions: dict[str, object] = {}
        """LCM channel -> its LCM subscription (the bus thread's)."""
        self.latest: dict[str, object] = {}
        self.sent_at: dict[str, float] = {}
        self.sent = self.superseded = 0
        self._lock = threading.Lock()

    def sources(self, topic: str) -> tuple[str, ...]:
        return VIEW_SOURCES.get(topic, (topic,) if topic in ch.CHANNELS else ())

    def want(self, topic: str, delta: int) -> None:
        with self._lock:
            for name in self.sources(topic):
                self.wanted[name] = max(0, self.wanted.get(name, 0) + delta)

    def sync_subscriptions(self) -> None:
        """Subscribes to the channels some client needs and drops the others (in the bus thread)."""
        with self._lock:
            needed = {name for name, n in self.wanted.items() if n > 0}
        for name in needed - set(self.subscriptions):
            self.subscriptions[name] = self.bus.subscribe(name, lambda msg, name=name: self._on(name, msg),
                                                          one_sender=False)
            log.info("subscribed %s", name)
        for name in set(self.subscriptions) - needed:
            self.bus.lcm.unsubscribe(self.subscriptions.pop(name))
            self.latest.pop(name, None)
            log.info("unsubscribed %s", name)

    def _on(self, name: str, msg) -> None:
        self.superseded += name in self.latest
        self.latest[name] = msg

    def flush(self, now: float) -> None:
        """Sends each channel's latest message whose channel has not sent within the rate limit."""
        for name in [n for n in self.latest if now - self.sent_at.get(n, -1e9) >= self.min_gap_s]:
            msg = self.latest.pop(name)
            self.sent_at[name] = now
            t_ns = time.time_ns()
            self.channels[name].log(json.dumps(plain(msg)).encode(), log_time=t_ns)
            for view, proto in foxglove_views(name, msg):
                self.views[view, type(proto).DESCRIPTOR.full_name].log(proto.SerializeToString(), log_time=t_ns)
            self.sent += 1


class Listener:
    """The server's callbacks: a client's subscription to a topic is a want of its LCM channels."""

    def __init__(self, live: LiveBus):
        self.live = live

    def on_subscribe(self, client, channel) -> None:
        self.live.want(channel.topic, +1)

    def on_unsubscribe(self, client, channel) -> None:
        self.live.want(channel.topic, -1)


def serve(bus: Bus, host: str, port: int, max_rate_hz: float, stop: threading.Event, ready=None) -> dict:
    """Runs the server until ``stop`` is set; returns what it sent. ``ready(server, live)`` is called once it
    listens (tests)."""
    import foxglove

    live = LiveBus(bus, max_rate_hz)
    server = foxglove.start_server(name="aquatrack", host=host, port=port, capabilities=[],
                                   server_listener=Listener(live))
    log.info("serving the bus on ws://%s:%d (no client publish)", host, server.port)
    if ready is not None:
        ready(server, live)
    try:
        while not stop.is_set():
            live.sync_subscriptions()
            if bus.handle(0.01):
                for _ in range(2000):  # drain what came (bounded): only the latest of each channel is kept
                    if not bus.handle(0.0):
                        break
            live.flush(time.monotonic())
    finally:
        server.stop()
    return {"sent": live.sent, "superseded": live.superseded}


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m services.tools.foxglove_live", description=__doc__.split("\n\n")[0])
    p.add_argument("--host", default="127.0.0.1", help="address to bind (0.0.0.0: every interface of this namespace)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (0: any free one, printed)")
    p.add_argument("--lcm-url", default=None, help="LCM provider URL ($LCM_DEFAULT_URL when not given)")
    p.add_argument("--bus-key-file", type=Path, default=None, help="the run's key, to read its signed channels")
    p.add_argument("--max-rate-hz", type=float, default=30.0, help="most messages per second per channel (latest wins)")
    p.add_argument("--duration-s", type=float, default=None, help="stop by itself after this long")
    ns = p.parse_args(argv)
    if ns.max_rate_hz <= 0:
        print(f"foxglove_live: --max-rate-hz {ns.max_rate_hz}: must be above 0", file=sys.stderr)
        return 2
    try:
        import foxglove  # noqa: F401
    except ImportError:
        print("foxglove_live: needs foxglove-sdk: pip install -e '.[foxglove]'", file=sys.stderr)
        return 2
    try:
        bus = Bus(ns.lcm_url, read_key(ns.bus_key_file))
    except BusKeyError as exc:
        print(f"foxglove_live: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    if ns.duration_s is not None:
        threading.Timer(ns.duration_s, stop.set).start()
    try:
        result = serve(bus, ns.host, ns.port, ns.max_rate_hz, stop,
                       lambda server, _live: print(f"foxglove_live: ws://{ns.host}:{server.port}", flush=True))
    except RuntimeError as exc:  # the port is taken, the address not ours
        print(f"foxglove_live: cannot serve on {ns.host}:{ns.port}: {exc}", file=sys.stderr)
        return 2
    print(f"foxglove_live: sent {result['sent']} messages ({result['superseded']} superseded by a later one)")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "foxglove_live"))
