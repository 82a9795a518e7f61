"""Who may send on one signed channel, and which of its messages are new: the pure core of the bus's
sender rules (bus.py stamps and verifies; this decides). No LCM, no clock: the caller passes the
monotonic time [s] and the wall time [us] of each decision. ``sender_seq`` is the send time, rising
across restarts; a message is accepted only above every one accepted before, after the receiver's own
start and from the channel's one sender. The rules, what they leave open, and why:
services/runtime/README.md.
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
