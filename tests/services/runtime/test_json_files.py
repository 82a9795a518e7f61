"""A run's compressed records (services.runtime.provenance.write_json_gz): the same records give the same bytes
(so a committed file's sha256 means its content), they read back whole, and a write that fails leaves the old
file as it was."""
import gzip
import json

import pytest

from services.runtime.provenance import read_json, write_json_gz


def test_the_same_records_give_the_same_bytes_and_read_back(tmp_path):
    records = {"candidates": [{"gains": {"yaw_kp": 0.1 * i}, "objective": [i, -0.5]} for i in range(200)]}
    a, b = write_json_gz(tmp_path / "a.json.gz", records), write_json_gz(tmp_path / "sub" / "b.json.gz", records)
    assert a.read_bytes() == b.read_bytes() and a.read_bytes()[:2] == b"\x1f\x8b"  # gzip, no timestamp in it
    assert read_json(a) == records and json.loads(gzip.decompress(a.read_bytes())) == records
    assert a.stat().st_size < len(json.dumps(records)) / 3
    (tmp_path / "plain.json").write_text(json.dumps(records))
    assert read_json(tmp_path / "plain.json") == records


def test_a_failed_write_leaves_the_old_file_whole(tmp_path):
    path = write_json_gz(tmp_path / "r.json.gz", {"n": 1})
    with pytest.raises(TypeError):
        write_json_gz(path, {"n": object()})
    assert read_json(path) == {"n": 1} and [p.name for p in tmp_path.iterdir()] == ["r.json.gz"]
