"""Who may send on one signed channel, and which of its messages are new: the pure core of the bus's
sender rules (services/runtime/bus.py stamps and verifies; this decides). No LCM, no clock: the caller
passes the monotonic time [s] and the wall time [us] of each decision.

``sender_seq`` is the sender's send time: ``max(previous + 1, wall clock [us])`` per sender and
channel (``next_seq``), so it rises strictly within a run *and* across a sender's restarts (a new
instance starts at its own start time, after every message of the old one), and it says when a
message was sent on any clock mode (``utime`` is the frame's time, simulated in lockstep; it takes no
part here). A receiver's ``ChannelGate`` accepts a message only if:

- clock rules (a network bus; ``floor_us`` None turns them off, for memq:// where nothing recorded off
  a network can come in): its ``sender_seq`` is not before the receiver started (less CLOCK_SKEW_S),
  not older than MAX_AGE_S and not more than CLOCK_SKEW_S ahead of the receiver's wall clock;
- it is above every ``sender_seq`` the channel has accepted from any sender (``high_seq``): a replayed
  recording can take no channel over, whoever sent it and however long its owner has been silent;
- it comes from the channel's sender: the first heard, or a new one once that one has been silent
  TAKEOVER_S (a restart); a second sender while the first is active is dropped and marks the channel
  conflicted for TAKEOVER_S (the robot side stops).

So a recording played back after its sender restarted is below ``high_seq``, and one played back to a
restarted receiver is below its floor. What is left: a message the receiver never got (held back by
someone on the network) can still come in once, in order, within MAX_AGE_S of its sending. The clocks
of the sending and receiving hosts must agree within CLOCK_SKEW_S (NTP/chrony); a backward step of a
sender's clock larger than that makes its messages look ahead until the clock has caught up, and a
restarted sender whose clock is behind the last accepted message is refused until then: both drop
commands (the robot stops), never obey old ones.
"""
from __future__ import annotations

from dataclasses import dataclass

TAKEOVER_S = 1.0
"""A new sender takes a one-owner channel over once the previous sender has been silent this long
(wall time) [s]: longer than a frame gap, shorter than a service's restart (backoff 0.5 s + start-up)."""
CLOCK_SKEW_S = 0.5
"""Largest difference between the sender's and the receiver's wall clocks accepted [s]: a message may
look this much ahead of the receiver's clock, or this much older than the receiver's start."""
MAX_AGE_S = 5.0
"""Oldest message accepted, by its ``sender_seq`` against the receiver's wall clock [s]: latency, a
receiver's stall (a checkpoint save) and clock skew; older is stale or held back, dropped."""
SEQ_NONE = -(2**63)
"""``high_seq`` of a channel that has accepted nothing yet."""


def next_seq(previous: int, wall_us: int) -> int:
    """The ``sender_seq`` after ``previous`` (-1 before the first): the wall time [us], strictly rising."""
    return max(previous + 1, wall_us)


@dataclass
class Sender:
    sender_id: int
    last_seq: int
    last_heard_s: float


@dataclass
class ChannelGate:
    """The sender rules of one signed channel at one receiver."""

    owner: str = "?"
    """The registry's owner of the channel, for the log."""
    floor_us: int | None = None
    """Wall time [us] before which no message can be new here (the receiver's start less the skew);
    None: no clock rules (memq://)."""
    sender: Sender | None = None
    high_seq: int = SEQ_NONE
    """Highest ``sender_seq`` accepted on this channel, from any sender."""
    conflict_until_s: float = 0.0
    took_over: tuple[int, float] | None = None
    """After an accepting ``check`` that changed the sender: (the previous sender's id, its silence [s])."""

    def own(self, sender_id: int) -> None:
        """This receiver publishes the channel: it is the sender from the start, and stays one."""
        self.sender = Sender(sender_id, -1, float("inf"))

    def conflicted(self, now_s: float) -> bool:
        return now_s < self.conflict_until_s

    def check(self, sender_id: int, seq: int, now_s: float, wall_us: int) -> str | None:
        """None when the message may pass (and is then recorded as heard), else why it is dropped."""
        if self.floor_us is not None:
            why = self._clock_rules(seq, wall_us)
            if why is not None:
                return why
        current = self.sender
        if current is not None and sender_id != current.sender_id and now_s - current.last_heard_s <= TAKEOVER_S:
            self.conflict_until_s = now_s + TAKEOVER_S
            return (f"second sender {sender_id:x} while {current.sender_id:x} is active "
                    f"(the channel's owner: {self.owner})")
        if seq <= self.high_seq:
            who = "this sender" if current is not None and sender_id == current.sender_id else "the channel"
            return f"sequence number {seq} not after {self.high_seq}, the last {who} had accepted (replayed)"
        self.took_over = None
        if current is None or sender_id != current.sender_id:
            if current is not None:
                self.took_over = (current.sender_id, now_s - current.last_heard_s)
            self.sender = Sender(sender_id, seq, now_s)
        else:
            current.last_seq, current.last_heard_s = seq, now_s
        self.high_seq = seq
        return None

    def _clock_rules(self, seq: int, wall_us: int) -> str | None:
        if seq < self.floor_us:
            return (f"sent {(self.floor_us - seq) / 1e6:.1f} s before this receiver started (less the "
                    f"{CLOCK_SKEW_S} s clock skew allowed): replayed, or the sender's clock is behind")
        if seq < wall_us - round(MAX_AGE_S * 1e6):
            return f"sent {(wall_us - seq) / 1e6:.1f} s ago, more than {MAX_AGE_S} s (replayed or held back)"
        if seq > wall_us + round(CLOCK_SKEW_S * 1e6):
            return (f"sent {(seq - wall_us) / 1e6:.1f} s ahead of this receiver's clock (more than "
                    f"{CLOCK_SKEW_S} s): the clocks disagree, or a forged sequence number")
        return None
