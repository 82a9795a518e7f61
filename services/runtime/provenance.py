"""Where a committed table the code reads came from, and whether it still matches the tree.

A derived table (the oracle's perception model, the PID gains, study 3's weakness tables) carries a
``provenance`` record: the exact command that made it, its seeds, and the sha256 of every input it
measured (model weights, the source files of what it measured, the search's own output it chose from).
``stale_inputs`` lists the inputs whose bytes now differ, so a test can fail on a table that no longer
describes the code. Writers go through ``write_json_atomic``: a table is replaced whole or not at all; a run's
per-trial or per-candidate records through ``write_json_gz`` (compact and gzip-compressed, the same bytes for
the same records, so that results/ stays small and its sha256 means the content), read back by ``read_json``.
"""
from __future__ import annotations

import datetime
import gzip
import json
import os
import tempfile
from pathlib import Path

from services.runtime.modelfile import sha256_of

ROOT = Path(__file__).resolve().parents[2]
"""The checkout: input paths in a record are relative to it."""


def relative(path: Path | str, root: Path = ROOT) -> str:
    """``path`` relative to ``root`` when inside it (a record holds no machine's paths), else as given."""
    path = Path(path)
    resolved = path.resolve()
    return str(resolved.relative_to(root)) if resolved.is_relative_to(root) else str(path)


def record(command: str, inputs, seeds=None, root: Path = ROOT) -> dict:
    """The provenance of a table made now by ``command`` from ``inputs`` (paths; relative to ``root``
    when inside it), with its ``seeds``."""
    digests = {relative(p, root): sha256_of(Path(root, p) if not Path(p).is_absolute() else p)
               for p in sorted({str(p) for p in inputs})}
    return {"command": command, "seeds": seeds,
            "made_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "inputs_sha256": digests}


def stale_inputs(provenance: dict, root: Path = ROOT) -> list[str]:
    """The recorded inputs that are missing or whose sha256 differs in ``root`` (empty: the table is current).
    A record without inputs is stale by definition."""
    inputs = provenance.get("inputs_sha256") or {}
    if not inputs:
        return ["(no inputs recorded)"]
    return [name for name, digest in inputs.items()
            if not Path(root, name).is_file() or sha256_of(Path(root, name)) != digest]


def write_json_gz(path: Path | str, value) -> Path:
    """Writes ``value`` as compact JSON, gzip-compressed with no timestamp in its header (the same records give the
    same bytes), to ``path`` (named *.json.gz) through a temporary file and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f, gzip.GzipFile(fileobj=f, mode="wb", mtime=0, filename="") as z:
            z.write(json.dumps(value, separators=(",", ":")).encode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_json(path: Path | str):
    """A JSON file's value; *.gz files decompressed (``write_json_gz``)."""
    path = Path(path)
    if path.suffix == ".gz":
        with gzip.open(path, "rt") as f:
            return json.load(f)
    return json.loads(path.read_text())


def write_json_atomic(path: Path | str, value) -> Path:
    """Writes ``value`` as indented JSON to ``path`` through a temporary file in the same folder and a
    rename, so an interrupted or failed write leaves the old file whole."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(json.dumps(value, indent=1) + "\n")
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
