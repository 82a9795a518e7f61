"""The sender rules of one signed channel (services/runtime/senders.py), on given clocks: no sleeps."""
from services.runtime.senders import CLOCK_SKEW_S, MAX_AGE_S, TAKEOVER_S, ChannelGate, next_seq

T0 = 1_800_000_000_000_000
"""A receiver's start on the wall clock [us]."""
S = 1_000_000
"""One second [us]."""


def gate(clock_rules: bool = True) -> ChannelGate:
    return ChannelGate("mux", T0 - round(CLOCK_SKEW_S * S) if clock_rules else None)


def test_next_seq_is_the_send_time_and_rises_even_when_the_clock_steps_back():
    assert next_seq(-1, T0) == T0 and next_seq(T0, T0 + 7) == T0 + 7
    assert next_seq(T0 + 7, T0 + 7) == T0 + 8 and next_seq(T0 + 8, T0 - 5 * S) == T0 + 9


def test_a_restarted_sender_takes_over_and_the_old_instance_recorded_never_does():
    g = gate()
    old = [T0 + i * 40_000 for i in range(10)]  # the first instance, 25 Hz
    assert all(g.check(1, seq, 10.0 + i * 0.04, seq) is None for i, seq in enumerate(old))
    restart_us = old[-1] + S  # a new instance, a second later: its seq is its send time
    assert g.check(2, restart_us, 11.4, restart_us) is None and g.took_over == (1, 11.4 - 10.36)
    now_s, now_us = 11.4 + TAKEOVER_S + 0.5, restart_us + round((TAKEOVER_S + 0.5) * S)  # the new one silent
    assert [g.check(1, seq, now_s, now_us) for seq in old] == [
        f"sequence number {seq} not after {restart_us}, the last the channel had accepted (replayed)" for seq in old]
    assert not g.conflicted(now_s) and g.sender.sender_id == 2


def test_a_restarted_receiver_refuses_what_was_sent_before_it_started():
    g = gate()
    before = T0 - round(CLOCK_SKEW_S * S) - 1
    assert "before this receiver started" in g.check(1, before, 0.0, T0 + 10)
    assert g.check(1, T0 - round(CLOCK_SKEW_S * S), 0.0, T0 + 10) is None  # within the skew: a live sender
    assert g.sender.sender_id == 1


def test_held_back_or_future_messages_are_refused_and_a_stale_replay_marks_no_conflict():
    g = gate()
    assert g.check(1, T0 + S, 1.0, T0 + S) is None
    late_us = T0 + S + 1 + round(MAX_AGE_S * S) + 1
    assert "more than" in g.check(2, T0 + S + 1, 1.0 + MAX_AGE_S, late_us)  # never heard, but too old now
    assert not g.conflicted(1.0 + MAX_AGE_S)
    assert "ahead of this receiver's clock" in g.check(1, late_us + round(CLOCK_SKEW_S * S) + 1, 1.0 + MAX_AGE_S,
                                                       late_us)
    assert g.high_seq == T0 + S  # nothing refused moved the mark


def test_a_second_active_sender_conflicts_and_a_channel_of_our_own_keeps_its_sender():
    g = gate()
    g.own(7)
    assert "second sender 8 while 7 is active" in g.check(8, T0 + S, 100.0, T0 + S) and g.conflicted(100.0)
    assert not g.conflicted(100.0 + TAKEOVER_S + 0.01)
    assert "second sender" in g.check(8, T0 + 2 * S, 1e6, T0 + 2 * S)  # a publisher never falls silent


def test_without_clock_rules_order_still_holds_across_senders():
    g = gate(clock_rules=False)  # memq://: an old log may be played in, in order
    assert g.check(1, 0, 0.0, T0) is None and g.check(1, 1, 0.01, T0) is None
    assert "replayed" in g.check(1, 1, 0.02, T0)
    assert "replayed" in g.check(2, 0, 5.0, T0)  # a takeover too must move forward
    assert g.check(2, 2, 5.0, T0) is None and g.took_over == (1, 5.0 - 0.01)
