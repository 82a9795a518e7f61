"""Kernel-side channel filtering of an LCM udpm socket (Linux classic BPF, SO_ATTACH_FILTER).

With udpm every process on the group receives every packet, and LCM's receive thread wakes for each one
before it drops the channels nobody subscribed to. On a small machine these wake-ups cost the stack
real time (bench: four idle listeners slowed the lockstep pipeline by 10-15%). A socket filter drops
those packets in the kernel instead: it passes an LCM short message (magic "LC02", then a sequence
number, then the NUL-terminated channel name) only when its channel is one of the process's own, and
passes every fragment of a large message ("LC03", whose later fragments carry no channel name) and
every packet it does not recognise, which LCM itself then drops as before. lcm-logger and lcm-spy are
separate programs with their own sockets: they still see every packet.

For UDP sockets the filter sees the packet from the UDP header on (8 bytes), so the LCM magic is at
byte 8 and a short message's channel name at byte 16.
"""
from __future__ import annotations

import ctypes
import os
import socket

SO_ATTACH_FILTER = 26
SO_DETACH_FILTER = 27
MAGIC_SHORT = 0x4C433032  # "LC02": a whole message in one packet
MAGIC_AT = 8
CHANNEL_AT = 16
SELF_TEST_CHANNEL = "LCM_SELF_TEST"
"""udpm's own start-up probe: always passed."""

# classic BPF opcodes (linux/filter.h)
LD_W_ABS, LD_H_ABS, LD_B_ABS, LD_W_LEN = 0x20, 0x28, 0x30, 0x80
JEQ_K, JGE_K, RET_K = 0x15, 0x35, 0x06
ACCEPT, DROP = 0xFFFFFFFF, 0


class _SockFilter(ctypes.Structure):
    _fields_ = [("code", ctypes.c_uint16), ("jt", ctypes.c_uint8), ("jf", ctypes.c_uint8), ("k", ctypes.c_uint32)]


class _SockFprog(ctypes.Structure):
    _fields_ = [("len", ctypes.c_uint16), ("filter", ctypes.POINTER(_SockFilter))]


def _channel_block(name: str) -> list[tuple[int, int, int, int]]:
    """Instructions that accept a short message on ``name`` and otherwise fall through to the next
    block: the packet must be long enough for the name and its NUL, and match them chunk by chunk."""
    text = name.encode() + b"\0"
    compares = []
    at = 0
    while at < len(text):
        size = 4 if len(text) - at >= 4 else 2 if len(text) - at >= 2 else 1
        load = {4: LD_W_ABS, 2: LD_H_ABS, 1: LD_B_ABS}[size]
        compares.append((load, CHANNEL_AT + at, int.from_bytes(text[at:at + size], "big")))
        at += size
    n = 2 + 2 * len(compares) + 1  # length check, compares, accept
    if n - 2 > 255:  # a classic BPF jump offset is one byte
        raise ValueError(f"channel name of {len(text) - 1} bytes: too long for the kernel filter")
    block = [(LD_W_LEN, 0, 0, 0), (JGE_K, 0, n - 2, CHANNEL_AT + len(text))]
    for load, offset, value in compares:
        block += [(load, 0, 0, offset), (JEQ_K, 0, n - len(block) - 2, value)]
    return block + [(RET_K, 0, 0, ACCEPT)]


def program(channels) -> list[tuple[int, int, int, int]]:
    """The filter passing the short messages of ``channels`` (exact names), every fragment and every
    packet that is not an LCM message; it drops the short messages of all other channels."""
    prog = [(LD_W_ABS, 0, 0, MAGIC_AT), (JEQ_K, 1, 0, MAGIC_SHORT),
            (RET_K, 0, 0, ACCEPT)]  # a fragment, or no LCM message: LCM decides
    for name in sorted(set(channels) | {SELF_TEST_CHANNEL}):
        prog += _channel_block(name)
    return prog + [(RET_K, 0, 0, DROP)]


def udp_sockets(port: int) -> set[int]:
    """File descriptors of this process's IPv4 UDP sockets bound to ``port`` (none without /proc)."""
    found = set()
    try:
        entries = os.listdir("/proc/self/fd")
    except OSError:
        return found
    for entry in entries:
        fd = int(entry)
        try:
            if not os.readlink(f"/proc/self/fd/{fd}").startswith("socket:"):
                continue
            sock = socket.socket(fileno=os.dup(fd))
        except OSError:
            continue
        try:
            if sock.family == socket.AF_INET and sock.type == socket.SOCK_DGRAM and sock.getsockname()[1] == port:
                found.add(fd)
        except OSError:
            pass
        finally:
            sock.close()
    return found


def attach(fd: int, channels) -> None:
    """Replaces the filter of socket ``fd`` by ``program(channels)`` (OSError if the kernel refuses,
    ValueError for a channel name too long to filter)."""
    prog = program(channels)
    instructions = (_SockFilter * len(prog))(*(_SockFilter(*i) for i in prog))
    fprog = _SockFprog(len(prog), ctypes.cast(instructions, ctypes.POINTER(_SockFilter)))
    with socket.socket(fileno=os.dup(fd)) as sock:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, bytes(memoryview(fprog)))


def detach(fd: int) -> None:
    with socket.socket(fileno=os.dup(fd)) as sock:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_DETACH_FILTER, 0)
        except OSError:  # no filter attached
            pass
