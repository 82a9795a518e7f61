"""Bus shell of the ROS 2 bridge (Cyclone DDS, ROS 2's names on the wire: topic rt/<name>, type
pkg::msg::dds_::Name_). Out: each --out-channels LCM message as its ROS 2 topics (reliable, keep last
--out-depth). In, with --ros-in: a driver's camera, odometry and depth through services/bridge/core.py's
gate into CAMERA_IMAGE, ROBOT_STATE and DEPTH (sensor-data QoS by default). It holds no bus key: it cannot
sign, so no command it could publish would pass a signed bus, and it publishes on LCM only those three
input channels. Its Cyclone configuration is deploy/cyclonedds.xml unless CYCLONEDDS_URI says otherwise."""
from __future__ import annotations

import argparse
import logging
import os
from pathlib import Path

from services.bridge.core import INPUT_CHANNELS, BridgeConfig, InputGate, check_config, out_channels
from services.ros2 import mapping
from services.ros2.types import Ros2Missing, typestore
from services.runtime.bus import Bus, wall_us
from services.runtime.errors import InputError
from services.runtime.service import ServiceRunner, bus_from_args, parse_config, run_service, service_parser

NAME = "bridge"
CYCLONE_CONFIG = Path(__file__).resolve().parents[2] / "deploy" / "cyclonedds.xml"
POLL_S = 0.005
"""How often the ROS 2 readers are looked at [s]: a fifth of a frame."""
log = logging.getLogger("aquatrack.bridge")


class DdsSide:
    """The bridge's DDS participant, its writers (one per topic, made on first use) and readers."""

    def __init__(self, cfg: BridgeConfig):
        os.environ.setdefault("CYCLONEDDS_URI", CYCLONE_CONFIG.as_uri())
        try:
            from cyclonedds.core import Policy, Qos
            from cyclonedds.domain import DomainParticipant
        except ImportError:
            raise Ros2Missing("the ROS 2 bridge needs cyclonedds: pip install -e '.[ros2]'") from None
        self.cfg, self.participant, self.store = cfg, DomainParticipant(cfg.domain_id), typestore(cfg.distro)
        self.out_qos = Qos(Policy.Reliability.Reliable(max_blocking_time=100_000_000), Policy.History.KeepLast(cfg.out_depth))
        reliability = (Policy.Reliability.BestEffort if cfg.in_reliability == "best_effort"
                       else Policy.Reliability.Reliable(max_blocking_time=100_000_000))
        self.in_qos = Qos(reliability, Policy.History.KeepLast(cfg.in_depth))
        self.writers: dict[str, object] = {}
        self.written: dict[str, int] = {}

    def _topic(self, name: str, msgtype: str):
        from cyclonedds.topic import Topic

        from services.ros2.dds import dds_type, wire_topic

        return Topic(self.participant, wire_topic(name), dds_type(msgtype, self.cfg.distro))

    def writer(self, topic: str):
        """The topic's writer, made on first use."""
        from cyclonedds.pub import DataWriter

        if topic not in self.writers:
            self.writers[topic] = DataWriter(self.participant, self._topic(topic, mapping.TOPICS[topic].msgtype),
                                             qos=self.out_qos)
        return self.writers[topic]

    def write(self, topic: str, ros) -> None:
        from services.ros2.dds import write_cdr

        write_cdr(self.writer(topic), bytes(self.store.serialize_cdr(ros, ros.__msgtype__)))
        self.written[topic] = self.written.get(topic, 0) + 1

    def reader(self, topic: str, msgtype: str):
        from cyclonedds.sub import DataReader

        return DataReader(self.participant, self._topic(topic, msgtype), qos=self.in_qos)


def build(bus: Bus, cfg: BridgeConfig) -> ServiceRunner:
    check_config(cfg)
    store = typestore(cfg.distro)
    dds = DdsSide(cfg)
    runner = ServiceRunner(NAME, bus)

    def relay(channel: str):
        def on_message(msg) -> None:
            try:
                pairs = mapping.to_ros(channel, msg, store)
            except mapping.MappingError as exc:  # counted and dropped by the bus, as any refused input
                raise InputError(f"no ROS 2 message for it: {exc}") from None
            for topic, ros in pairs:
                dds.write(topic, ros)
        return on_message

    for channel in out_channels(cfg):
        for topic in (t for t, spec in mapping.TOPICS.items() if spec.channel == channel):
            dds.writer(topic)  # made before the first message, so that discovery has matched the readers by then
        bus.subscribe(channel, relay(channel))
    if cfg.ros_in:
        from cyclonedds.internal import InvalidSample

        from services.ros2.dds import from_dds

        gate = InputGate(cfg)
        readers = {topic: (dds.reader(topic, msgtype), msgtype) for topic, (msgtype, _ch) in gate.topics.items()}

        def poll() -> float:
            for topic, (reader, msgtype) in readers.items():
                try:
                    samples = reader.take(N=16)
                except Exception:  # a sample Cyclone cannot deserialise
                    bus.counters.decode_errors += 1
                    continue
                for sample in samples:
                    if isinstance(sample, InvalidSample):  # a writer's dispose or end: no data
                        continue
                    taken = gate.take(topic, from_dds(sample, msgtype, cfg.distro), wall_us())
                    if taken is None:
                        bus.counters.dropped += 1
                        continue
                    channel, msg = taken
                    if channel not in INPUT_CHANNELS:  # by construction never: the gate maps to inputs only
                        raise AssertionError(f"the bridge never publishes {channel}")
                    bus.publish(channel, msg)
                    bus.counters.received += 1
            return POLL_S

        runner.set_poll(poll)
        runner.add_shutdown(lambda: log.info("inputs: %d frames (%d resized), dropped %s", gate.frames, gate.resized,
                                             gate.dropped or "none"))
    runner.add_shutdown(lambda: log.info("written on ROS 2: %s", dds.written or "nothing"))
    return runner


def build_parser() -> argparse.ArgumentParser:
    return service_parser(NAME, "ROS 2 bridge on Cyclone DDS: LCM channels out as ROS 2 topics; with --ros-in a "
                                "ROS 2 driver's camera, odometry and depth in.", BridgeConfig)


def create(argv=None) -> ServiceRunner:
    parser = build_parser()
    if parser.parse_args(argv).bus_key_file is not None:  # before the config is logged: one line
        raise ValueError("--bus-key-file: the bridge holds no bus key (it cannot sign, so it cannot send a command "
                         "a signed bus accepts); it reads signed channels as received")
    ns, cfg = parse_config(parser, BridgeConfig, argv)
    try:
        runner = build(bus_from_args(ns), cfg)
    except Ros2Missing as exc:
        raise ValueError(str(exc)) from None
    runner.apply_args(ns)
    return runner


if __name__ == "__main__":
    raise SystemExit(run_service(create))
