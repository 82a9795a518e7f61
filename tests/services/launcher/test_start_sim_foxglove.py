"""deploy/start-sim.sh --foxglove PORT: the live server runs in the run's namespace and the host's Foxglove
reaches it on 127.0.0.1:PORT through the relay; a client sees the commands live and cannot publish."""
from __future__ import annotations

import json
import os
import socket
import struct
import subprocess
import time

import pytest
from websockets.exceptions import WebSocketException
from websockets.sync.client import connect

from tests.conftest import ROOT


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("nested", [False, True], ids=["same-namespace", "relayed-from-a-namespace-of-its-own"])
def test_start_sim_serves_the_live_bus_to_a_foxglove_client_on_the_host(tmp_path, nested):
    """Run from inside the tests' namespace (the server's port is this side's) and as from a host (start-sim
    makes a namespace of its own, nested in the tests' one, and relays the port out of it)."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not (nested and k in ("AQUATRACK_ISOLATED", "LCM_DEFAULT_URL"))}
    run = subprocess.Popen([str(ROOT / "deploy" / "start-sim.sh"), "--foxglove", str(port), "--frames", "500",
                            "--clock", "realtime", "--mode", "pid_only", "--quiet", "--no-record", "--report-dir",
                            str(tmp_path / "run")],
                           cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    received, info, last = 0, None, None
    try:
        t0 = time.monotonic()
        while info is None and time.monotonic() - t0 < 120 and run.poll() is None:
            try:
                with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], open_timeout=2) as ws:
                    info = json.loads(ws.recv(timeout=10))
                    channels = {}
                    while "ROBOT_CMD" not in channels:
                        msg = json.loads(ws.recv(timeout=10))
                        channels.update({c["topic"]: c["id"] for c in msg.get("channels", [])})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 3, "channelId": channels["ROBOT_CMD"]}]}))
                    t_end = time.monotonic() + 5
                    while time.monotonic() < t_end and received < 20:
                        frame = ws.recv(timeout=5)
                        received += isinstance(frame, bytes) and frame[0] == 1 and struct.unpack_from("<I", frame, 1)[0] == 3
            except (OSError, TimeoutError, EOFError, WebSocketException) as exc:  # not serving yet, or the run ended
                last = exc
                time.sleep(0.3)
        out = run.communicate(timeout=240)[0]
    finally:
        if run.poll() is None:
            run.kill()
    assert info is not None, f"never connected ({last!r}): {out[-1500:]}"
    assert "clientPublish" not in info["capabilities"]
    assert received >= 20 and run.returncode == 0, (received, out[-1500:])
