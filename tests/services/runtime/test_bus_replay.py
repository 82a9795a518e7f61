"""No replayed message is obeyed on a signed channel (issue 26): authentic traffic of one sender is
recorded off the bus (raw packets, as lcm-logger keeps them) and played back after the sender restarted
and its new instance fell silent beyond the takeover time, or to a restarted receiver; on every signed
channel, and into the simulator as the robot's driver. The rules are services/runtime/senders.py's."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import lcm
import pytest

import aquatrack
from services.runtime import channels as ch
from services.runtime.bus import CLOCK_SKEW_S, TAKEOVER_S, Bus, write_key
from tests.conftest import ROOT
from tests.helpers import valid_message

SIGNED = sorted(name for name, spec in ch.CHANNELS.items() if spec.signed)
FRAMES = 12
"""Messages recorded per case."""
CASES = [(name, True) for name in SIGNED] + [(ch.ROBOT_CMD, False)]
"""Every signed channel with a key, and the command channel unauthenticated (a verbatim replay is
refused there too; a forger is not)."""


def pump(*buses: Bus, quiet_s: float = 0.15) -> None:
    """Handles the buses until none has had a packet for ``quiet_s``."""
    deadline = time.monotonic() + quiet_s
    while time.monotonic() < deadline:
        for bus in buses:
            while bus.handle(0.005):
                deadline = time.monotonic() + quiet_s


def receiver(url: str, key: bytes | None, *channels: str) -> tuple[Bus, list]:
    """A receiver of ``channels`` and what it executed: (channel, sender_id, sender_seq)."""
    bus, executed = Bus(url, key), []
    for name in channels:
        bus.subscribe(name, lambda m, name=name: executed.append((name, m.sender_id, m.sender_seq)))
    return bus, executed


def recorder(url: str, channel: str) -> tuple[Bus, list[bytes]]:
    bus, packets = Bus(url), []
    bus.subscribe_raw(f"^{channel}$", lambda _c, data: packets.append(bytes(data)))
    return bus, packets


def send(bus: Bus, channel: str, count: int) -> None:
    for i in range(count):
        bus.publish(channel, valid_message(channel, i))
        time.sleep(0.004)


def play(url: str, channel: str, packets: list[bytes]) -> None:
    """The recording played back onto ``channel``, byte for byte."""
    player = lcm.LCM(url)
    for data in packets:
        player.publish(channel, data)
        time.sleep(0.004)


def key_for(keyed: bool) -> bytes | None:
    return os.urandom(32) if keyed else None


@pytest.mark.parametrize(("channel", "keyed"), CASES)
def test_recording_replayed_after_the_sender_restarted_and_fell_silent_is_not_obeyed(udpm_url, channel, keyed):
    key = key_for(keyed)
    rx, executed = receiver(udpm_url, key, channel)
    rec, recording = recorder(udpm_url, channel)
    first = Bus(udpm_url, key)
    send(first, channel, FRAMES)
    pump(rx, rec)
    assert len(executed) == len(recording) == FRAMES  # authentic traffic: obeyed, and recorded
    time.sleep(TAKEOVER_S + 0.2)  # the sender's restart: its next instance, a new sender id, takes over
    restarted = Bus(udpm_url, key)
    send(restarted, channel, 2)
    pump(rx)
    assert len(executed) == FRAMES + 2 and executed[-1][1] == restarted.sender_id
    time.sleep(TAKEOVER_S + 0.3)  # the new instance silent beyond the takeover time
    foreign = rx.counters.foreign
    play(udpm_url, channel, recording)
    pump(rx)
    assert len(executed) == FRAMES + 2, "a replayed message was obeyed"
    assert rx.counters.foreign - foreign == FRAMES and not rx.conflicted(channel)
    send(restarted, channel, 1)  # the live sender is still obeyed after the attempt
    pump(rx)
    assert len(executed) == FRAMES + 3 and executed[-1][1] == restarted.sender_id


@pytest.mark.parametrize(("channel", "keyed"), CASES)
def test_recording_replayed_to_a_restarted_receiver_is_not_obeyed(udpm_url, channel, keyed):
    key = key_for(keyed)
    rx, executed = receiver(udpm_url, key, channel)
    rec, recording = recorder(udpm_url, channel)
    sender = Bus(udpm_url, key)
    send(sender, channel, FRAMES)
    pump(rx, rec)
    assert len(executed) == len(recording) == FRAMES
    time.sleep(CLOCK_SKEW_S + 0.2)  # the receiver's restart (the launcher's backoff alone is 0.5 s)
    rx2, executed2 = receiver(udpm_url, key, channel)
    play(udpm_url, channel, recording)
    pump(rx2)
    assert executed2 == [], "a replayed message was obeyed as the first heard"
    assert rx2.counters.foreign == FRAMES
    send(sender, channel, 1)  # the recorded sender, still running, is obeyed by the new receiver
    pump(rx2)
    assert len(executed2) == 1 and executed2[0][1] == sender.sender_id


def test_a_rate_proposal_played_onto_another_rate_channel_does_not_verify(udpm_url):
    key = os.urandom(32)
    rx, executed = receiver(udpm_url, key, ch.DQN_RATE, ch.SPIRAL_RATE)
    rec, recording = recorder(udpm_url, ch.PID_RATE)
    send(Bus(udpm_url, key), ch.PID_RATE, FRAMES)  # the same type, the same key, fresh
    pump(rec)
    assert len(recording) == FRAMES
    for other in (ch.DQN_RATE, ch.SPIRAL_RATE):
        play(udpm_url, other, recording)
    pump(rx)
    assert executed == [] and rx.counters.foreign == 2 * FRAMES


def command(yaw: float) -> aquatrack.robot_cmd_t:
    msg = aquatrack.robot_cmd_t()
    msg.utime, msg.frame_seq, msg.yaw_rate_rad_s = 1000, -1, yaw
    return msg


def test_simulated_robot_does_not_obey_a_recorded_mux_after_the_mux_restarted(udpm_url, tmp_path):
    """The attack of issue 26 on the simulator (the robot's driver): 25 Hz commands of one mux recorded,
    the mux restarted and silent for longer than the takeover time, the recording played back."""
    key_file = write_key(tmp_path / "bus.key")
    key = key_file.read_bytes()
    sim = subprocess.Popen([sys.executable, "-m", "services.sim", "--lcm-url", udpm_url, "--clock", "realtime",
                            "--scenario", "static", "--log-level", "ERROR", "--duration-s", "30",
                            "--bus-key-file", str(key_file)], cwd=ROOT)
    watch, yaw = Bus(udpm_url), []
    watch.subscribe(ch.ROBOT_STATE, lambda m: yaw.append(m.angular_velocity_rad_s[2]))
    rec, recording = recorder(udpm_url, ch.ROBOT_CMD)

    def command_for(bus: Bus | None, seconds: float, yaw_rad_s: float, packets: list[bytes] | None = None) -> list:
        yaw.clear()
        end, i = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            if bus is not None:
                bus.publish(ch.ROBOT_CMD, command(yaw_rad_s))
            elif packets and i < len(packets):
                rec.lcm.publish(ch.ROBOT_CMD, packets[i])
            i += 1
            tick = time.monotonic() + 0.04
            while time.monotonic() < tick:
                watch.handle(0.005)
                rec.handle(0.0)
        return list(yaw)

    try:
        deadline = time.monotonic() + 60
        while not yaw and time.monotonic() < deadline:
            watch.handle(0.05)
        assert yaw, "the simulator never published ROBOT_STATE"
        obeyed = command_for(Bus(udpm_url, key), 2.0, 0.4)[-10:]  # the first mux, recorded
        packets = list(recording)
        command_for(None, TAKEOVER_S + 0.2, 0.0)  # the mux restarts: its next instance takes over,
        command_for(Bus(udpm_url, key), 0.4, 0.0)
        command_for(None, TAKEOVER_S + 0.5, 0.0)  # then falls silent beyond the takeover time
        replayed = command_for(None, 2.0, 0.0, packets)[-25:]
    finally:
        sim.terminate()
        sim.wait(10)
    assert len(packets) >= 40 and len(obeyed) == 10 and len(replayed) > 10
    assert abs(sum(obeyed) / len(obeyed)) > 0.2  # the live mux was followed
    assert max(abs(r) for r in replayed) < 0.05  # its recording was not
