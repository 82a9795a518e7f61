"""A byte relay between a TCP port and a Unix socket, each connection in turn its own pair: how a WebSocket
served inside the run's private network namespace (deploy/isolated-bus.sh) reaches the host, since a Unix
socket's file is seen from both sides. ``deploy/start-sim.sh --foxglove`` runs one each side.

    python -m services.tools.relay --tcp 127.0.0.1:8765 --unix /tmp/fox.sock --listen tcp    # the host side
    python -m services.tools.relay --tcp 127.0.0.1:8765 --unix /tmp/fox.sock --listen unix   # inside
"""
from __future__ import annotations

import asyncio
import signal
import sys
from pathlib import Path

from services.runtime.cli import OneLineParser, run_tool


async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    try:
        while data := await reader.read(65536):
            writer.write(data)
            await writer.drain()
    except (ConnectionError, asyncio.IncompleteReadError, asyncio.CancelledError):
        pass  # a side closed, or the relay stops
    finally:
        writer.close()


async def relay(listen: str, host: str, port: int, path: Path, ready=None) -> None:
    async def on_client(reader, writer):
        try:
            if listen == "tcp":
                peer_reader, peer_writer = await asyncio.open_unix_connection(str(path))
            else:
                peer_reader, peer_writer = await asyncio.open_connection(host, port)
        except OSError:
            writer.close()  # nothing serves the other side (yet): this client may try again
            return
        try:
            await asyncio.gather(_pipe(reader, peer_writer), _pipe(peer_reader, writer))
        except asyncio.CancelledError:
            pass

    if listen == "tcp":
        server = await asyncio.start_server(on_client, host, port)
    else:
        path.unlink(missing_ok=True)
        server = await asyncio.start_unix_server(on_client, str(path))
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        asyncio.get_running_loop().add_signal_handler(sig, stop.set)
    if ready is not None:
        ready()
    async with server:
        await stop.wait()
    if listen == "unix":
        path.unlink(missing_ok=True)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m services.tools.relay", description=__doc__.split("\n\n")[0])
    p.add_argument("--tcp", required=True, help="HOST:PORT of the TCP side")
    p.add_argument("--unix", type=Path, required=True, help="path of the Unix socket")
    p.add_argument("--listen", choices=("tcp", "unix"), required=True, help="which side accepts connections")
    ns = p.parse_args(argv)
    host, _, port = ns.tcp.rpartition(":")
    if not host or not port.isdigit():
        print(f"relay: --tcp {ns.tcp}: expected HOST:PORT", file=sys.stderr)
        return 2
    try:
        asyncio.run(relay(ns.listen, host, int(port), ns.unix))
    except OSError as exc:
        print(f"relay: cannot listen on {ns.tcp if ns.listen == 'tcp' else ns.unix}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(run_tool(main, "relay"))
