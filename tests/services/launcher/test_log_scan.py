"""The count of events past a damaged spot of an lcm-log (services/launcher/dryrun.py events_after), on logs
built by hand in LCM's event format: sync word, event number, timestamp, channel length, data length."""
from __future__ import annotations

from services.launcher.dryrun import LOG_HEADER, LOG_SYNC, events_after


def event(n: int, channel: str, payload: bytes, data_len: int | None = None) -> bytes:
    name = channel.encode()
    return LOG_HEADER.pack(0xEDA1DA01, n, 1000 * n, len(name), len(payload) if data_len is None else data_len) + name + payload


def test_an_intact_event_where_the_reader_stopped_counts():
    """LCM refuses an intact event whose next header is garbled; the intact one is found, the garbled one not."""
    first = event(0, "A", b"x" * 10)
    garbled = bytearray(event(1, "B", b"y" * 10))
    garbled[:4] = bytes(b ^ 0xFF for b in garbled[:4])
    log = first + bytes(garbled) + event(2, "A", b"z" * 10)
    assert events_after(log, 0) == {"A": 2}


def test_a_garbled_length_does_not_hide_the_events_behind_it():
    log = event(0, "B", b"y" * 10, data_len=60) + event(1, "A", b"x" * 10) + event(2, "A", b"x" * 10) + b"\0" * 40
    assert events_after(log, 0) == {"A": 2}


def test_a_sync_word_inside_the_data_keeps_the_event_whole():
    log = event(0, "A", b"ab" + LOG_SYNC + b"cd") + event(1, "A", b"x" * 4)
    assert events_after(log, 0) == {"A": 2}
