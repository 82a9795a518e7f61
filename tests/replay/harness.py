"""Process replay (openpilot's manner): a recorded lcm-log drives one service in lockstep.

The service is built by its own ``create()`` on a memq:// bus; each logged message on one of its input
channels is published there in the recorded order (read with lcm.EventLog, so the order is fixed), and
the bus is drained after each one, so every output is caused by exactly the inputs before it. What the
service publishes on its output channels is collected and compared, field by field with tolerances,
with stored references (timestamps ignored). AQUATRACK_REGEN_REPLAY=1 (or pytest --regen-replay)
writes the references anew.
"""
from __future__ import annotations

import importlib
import json
import math
from pathlib import Path

import lcm

from services.launcher.processes import process
from services.tools.echo import to_plain

HERE = Path(__file__).resolve().parent
LOGS, REFS = HERE / "logs", HERE / "refs"
IGNORED_FIELDS = {"utime", "real_time_factor", "sender_id", "sender_seq", "auth_tag"}
"""Timestamps, wall-clock figures and the transport's sender fields (random per process; tests/services/runtime/test_bus.py)."""


def replay(service: str, log_path: Path, argv: list[str], inputs: tuple[str, ...] | None = None) -> list[tuple[str, dict]]:
    """Outputs of ``service`` fed the log's messages on ``inputs`` (default: the process list's, for the
    variant ``argv`` selects)."""
    proc = process(service)
    variant = proc.variant(argv)
    inputs = inputs or variant.inputs
    module = importlib.import_module(proc.module + ".__main__")
    runner = module.create([*argv, "--lcm-url", "memq://", "--log-level", "WARNING"])
    bus = runner.bus
    outputs: list[tuple[str, dict]] = []
    for name in variant.outputs:
        bus.subscribe(name, lambda msg, name=name: outputs.append((name, to_plain(msg))), validate=False)
    def drain() -> None:
        while True:
            if variant.trigger is None:  # a service with its own clock (the simulator in lockstep)
                runner.poll_once()
            if not bus.handle(0.0):
                break

    drain()
    for event in lcm.EventLog(str(log_path), "r"):
        if event.channel in inputs:
            bus.lcm.publish(event.channel, event.data)
            drain()
    runner.end_of_input()  # the log's last frame
    drain()
    runner.close()
    return outputs


def compare(actual, expected, rtol: float, atol: float, path: str = "") -> list[str]:
    """Differences between two plain values, as 'path: actual != expected' strings."""
    if isinstance(expected, dict):
        diffs = []
        for key, value in expected.items():
            if key not in IGNORED_FIELDS:
                diffs += compare(actual.get(key), value, rtol, atol, f"{path}.{key}")
        return diffs
    if isinstance(expected, list):
        if not isinstance(actual, list) or len(actual) != len(expected):
            return [f"{path}: length {len(actual) if isinstance(actual, list) else actual} != {len(expected)}"]
        return [d for i, (a, e) in enumerate(zip(actual, expected)) for d in compare(a, e, rtol, atol, f"{path}[{i}]")]
    if isinstance(expected, float) or isinstance(actual, float):
        if actual is None or not math.isclose(actual, expected, rel_tol=rtol, abs_tol=atol):
            return [f"{path}: {actual} != {expected}"]
        return []
    return [] if actual == expected else [f"{path}: {actual!r} != {expected!r}"]


def strip_ignored(value):
    """The plain value without timestamps and wall-clock figures (kept out of the references)."""
    if isinstance(value, dict):
        return {k: strip_ignored(v) for k, v in value.items() if k not in IGNORED_FIELDS}
    if isinstance(value, list):
        return [strip_ignored(v) for v in value]
    return value


def check(name: str, outputs: list[tuple[str, dict]], regenerate: bool, rtol: float = 1e-5, atol: float = 1e-6) -> None:
    ref_path = REFS / f"{name}.json"
    if regenerate or not ref_path.is_file():
        ref_path.parent.mkdir(parents=True, exist_ok=True)
        ref_path.write_text(json.dumps([[c, strip_ignored(m)] for c, m in outputs], indent=0))
        if not regenerate:
            raise AssertionError(f"no reference {ref_path.name}: written now; check it in and rerun")
        return
    expected = json.loads(ref_path.read_text())
    assert [c for c, _ in outputs] == [c for c, _ in expected], "the sequence of output channels differs"
    diffs = [d for (c, a), (_, e) in zip(outputs, expected) for d in compare(a, e, rtol, atol, c)]
    assert not diffs, f"{len(diffs)} fields differ, first: {diffs[:5]}"
