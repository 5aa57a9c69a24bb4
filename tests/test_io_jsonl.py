"""dyn3d.io.jsonl: one writer beside the one reader; a refused row never leaves half a file."""

from __future__ import annotations

import json

import pytest

from dyn3d.io.jsonl import append_jsonl, jsonl_text, read_jsonl, write_jsonl


def test_write_then_read_round_trips_utf8_and_refuses_nan_keeping_the_old_file(tmp_path):
    p = tmp_path / "rows.jsonl"
    rows = [{"id": "é", "x": [1, 2.5]}, {"id": 2, "y": None}]
    write_jsonl(p, rows)
    assert read_jsonl(p) == rows and "é" in p.read_text(encoding="utf-8")  # no ASCII escapes
    assert p.read_text(encoding="utf-8") == "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in rows)
    with pytest.raises(ValueError, match="jsonl row 1: Out of range float"):
        write_jsonl(p, [{"id": 3}, {"id": 4, "s": float("inf")}])
    assert read_jsonl(p) == rows  # atomic: the refused rows replaced nothing
    write_jsonl(p, [{"s": float("nan")}], allow_nan=True)
    assert p.read_text() == '{"s": NaN}\n'
    with pytest.raises(ValueError, match="jsonl row 0: expected a mapping, got list"):
        jsonl_text([[1, 2]])


def test_append_to_a_path_and_to_an_open_log(tmp_path):
    p = tmp_path / "log.jsonl"
    assert append_jsonl(p, [{"step": 1}, {"step": 2}]) == 2
    with p.open("a", encoding="utf-8") as fh:
        assert append_jsonl(fh, [{"step": 3}]) == 1
        with pytest.raises(ValueError, match="jsonl row 1"):
            append_jsonl(fh, [{"step": 4}, {"step": float("nan")}])  # encoded first: nothing written
    assert [r["step"] for r in read_jsonl(p)] == [1, 2, 3]
