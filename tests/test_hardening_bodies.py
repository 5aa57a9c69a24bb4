"""Issue 22, class 3: untrusted bodies and files, bounded, each summarised in one line.

A stub endpoint on 127.0.0.1 (started here) sends deeply nested JSON and other unreadable bodies;
URLs carry credentials; frames folders hold decompression bombs; result and summary files are
malformed. Each must become a failed row or a one-line refusal (exit 2), never a traceback, and
leave what was already written as it was.
"""

from __future__ import annotations

import json
import struct
import threading
import time
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest
from _eval_fixtures import synthetic_rows, write_rows
from PIL import Image

from dyn3d.cli import main
from dyn3d.eval import evaluate
from dyn3d.eval.results import read_results
from dyn3d.models.base import FailedResponse
from dyn3d.models.images import ImageRefusedError, check_image, load_images
from dyn3d.models.openai_compat import OpenAIChat

DEPTH = 100_000  # far past Python's recursion limit


class _Body(BaseHTTPRequestHandler):
    """Answers every POST with ``body`` (status 200) and records the headers it got."""

    protocol_version = "HTTP/1.1"
    body = b""
    seen: list = []

    def do_POST(self):  # noqa: N802 (http.server API)
        self.rfile.read(int(self.headers["Content-Length"]))
        type(self).seen.append(dict(self.headers))
        data = type(self).body(len(type(self).seen)) if callable(type(self).body) else type(self).body
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


@pytest.fixture
def endpoint():
    _Body.seen = []
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Body)
    srv.daemon_threads = True
    threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True).start()
    yield srv.server_address[1]
    srv.shutdown()
    srv.server_close()


def _ok(text: str = "Answer: A") -> bytes:
    return json.dumps({"choices": [{"message": {"content": text}}]}).encode()


def _nested(depth: int) -> bytes:
    return b"[" * depth + b"]" * depth


@pytest.mark.parametrize("body", [
    _nested(DEPTH),  # the whole body
    b'{"choices": [{"message": {"content": ' + _nested(DEPTH) + b"}}]}",  # inside the content
    b'{"choices": [{"message": {"content": ' + _nested(500) + b"}}]}",  # parsable, but no text
    b'{"choices": [{"message": {"content": 1' + b"0" * 5000 + b"}}]}",  # a number too long to convert
    b'{"choices": ["x"]}',
])  # fmt: skip
def test_any_body_becomes_a_failed_row_and_the_run_goes_on(endpoint, tmp_path, body):
    data = write_rows(tmp_path / "d", synthetic_rows(3))
    # the first question gets the hostile body, the next ones a normal answer
    _Body.body = lambda n: body if n == 1 else _ok()
    model = OpenAIChat(f"http://127.0.0.1:{endpoint}/v1", "m", retries=0, timeout=5.0, concurrency=1)
    s = evaluate(data, model, tmp_path / "o", progress=False, plots=False, batch_size=1)
    rows = read_results(tmp_path / "o" / "results.jsonl")
    assert len(rows) == 3 and rows[0]["error"] and "\n" not in rows[0]["error"]
    assert len(rows[0]["error"]) < 1000
    assert [bool(r.get("error")) for r in rows] == [True, False, False]
    assert s["failed"] == 1 and s["total"] == 2


def test_nested_body_is_not_retried(endpoint):
    _Body.body = _nested(DEPTH)
    model = OpenAIChat(f"http://127.0.0.1:{endpoint}/v1", "m", retries=3, backoff=0.01, timeout=5.0)
    (out,) = model.generate([([], "Q?")])
    assert isinstance(out, FailedResponse) and "nested too deeply" in out.error
    assert len(_Body.seen) == 1  # the same body would come back: not asked again


def test_url_credentials_are_sent_and_never_written(endpoint, tmp_path, capsys):
    user, password = "alice", "s3cret-pass-9876"
    _Body.body = lambda n: _ok(f"Answer: B (hello {user}:{password})")
    data = write_rows(tmp_path / "d", synthetic_rows(2))
    spec = f"openai:http://{user}:{password}@127.0.0.1:{endpoint}/v1@m"
    rc = main(["bench", "eval", "--data", str(data), "--out", str(tmp_path / "o"), "--model", spec,
               "--no-progress", "--no-plots"])  # fmt: skip
    printed = capsys.readouterr()
    assert rc == 0
    headers = {k.lower(): v for k, v in _Body.seen[0].items()}
    assert headers["authorization"].startswith("Basic ")  # sent as HTTP basic auth
    written = [p for p in (tmp_path / "o").rglob("*") if p.is_file()]
    assert {p.name for p in written} >= {"results.jsonl", "eval_settings.json", "summary.json", "tables.md"}
    for p in written:
        assert password.encode() not in p.read_bytes(), p
    assert password not in printed.out + printed.err
    rows = read_results(tmp_path / "o" / "results.jsonl")
    assert rows[0]["model"] == f"openai:http://***@127.0.0.1:{endpoint}/v1@m"


# ---------------------------------------------------------------------- decompression bombs


def _png_bomb(path: Path, side: int = 100_000) -> Path:
    """A PNG whose header claims ``side`` × ``side`` 8-bit grey pixels (10 G pixels): a few bytes."""

    def chunk(kind: bytes, payload: bytes) -> bytes:
        return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))

    ihdr = struct.pack(">IIBBBBB", side, side, 8, 0, 0, 0, 0)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 1024)) + chunk(b"IEND", b"")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def test_a_bomb_frame_is_refused_in_one_line(tmp_path):
    bomb = _png_bomb(tmp_path / "frame_0000.jpg")
    assert bomb.stat().st_size < 2000
    for call in (lambda: load_images([bomb], where="question 7"), lambda: check_image(bomb)):
        with pytest.raises(ImageRefusedError, match=r"frame_0000\.jpg: refused as a decompression bomb") as e:
            call()
        assert "\n" not in str(e.value)


def test_a_bomb_frame_never_leaves_for_an_endpoint(endpoint, tmp_path):
    _Body.body = _ok()
    bomb = _png_bomb(tmp_path / "f" / "frame_0000.jpg")
    model = OpenAIChat(f"http://127.0.0.1:{endpoint}/v1", "m", retries=0, timeout=5.0)
    with pytest.raises(ImageRefusedError, match="decompression bomb"):
        model.generate([([bomb], "Q?")])
    assert _Body.seen == []


def test_a_truncated_frame_is_refused_naming_it(tmp_path):
    p = tmp_path / "frame_0003.jpg"
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(p)
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(ImageRefusedError, match=r"frame_0003\.jpg: not a readable image"):
        load_images([p])


# ---------------------------------------------------------------------- result and summary files


@pytest.mark.parametrize("line,why", [
    ("[1, 2]", "got a list"),
    ('{"type_name": "B1"}', "got no 'id'"),
    ("{" * 100_000, "not valid JSON"),
])  # fmt: skip
def test_a_malformed_results_row_gives_file_and_line(tmp_path, capsys, line, why):
    out = tmp_path / "o"
    out.mkdir()
    good = json.dumps({"id": "q00000", "model": "oracle", "is_correct": True}) + "\n"
    (out / "results.jsonl").write_text(good + line + "\n" + good)
    before = (out / "results.jsonl").read_bytes()
    rc = main(["bench", "merge-results", "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, err
    assert "results.jsonl:2: " in err[0] and why in err[0]
    assert (out / "results.jsonl").read_bytes() == before


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", '"a string"'])
def test_a_corrupt_summary_gives_one_line_naming_it(tmp_path, capsys, text):
    out = tmp_path / "o"
    out.mkdir()
    (out / "results.jsonl").write_text(json.dumps({"id": "q1", "is_correct": True}) + "\n")
    (out / "summary.json").write_text(text)
    rc = main(["bench", "merge-results", "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "summary.json" in err[0], err
    assert (out / "summary.json").read_text() == text


def test_settings_never_store_url_credentials():
    from dyn3d.eval.config import EvalConfig
    from dyn3d.eval.settings import run_settings

    s = run_settings(EvalConfig(), "openai:http://bob:hunter2222@10.0.0.1:8000/v1@qwen")
    assert s["model"] == "openai:http://***@10.0.0.1:8000/v1@qwen"


class _SlowHeaders(BaseHTTPRequestHandler):
    """Sends its status line and headers one byte every 0.1 s (a per-read timeout never fires)."""

    protocol_version = "HTTP/1.1"

    def do_POST(self):  # noqa: N802 (http.server API)
        self.rfile.read(int(self.headers["Content-Length"]))
        try:
            for b in b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nX-Pad: " + b"a" * 500:
                self.wfile.write(bytes([b]))
                self.wfile.flush()
                time.sleep(0.1)
        except OSError:
            pass  # the client hung up at its deadline

    def log_message(self, *args):
        pass


def test_the_total_deadline_also_cuts_trickled_headers():
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _SlowHeaders)
    srv.daemon_threads = True
    threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True).start()
    try:
        model = OpenAIChat(f"http://127.0.0.1:{srv.server_address[1]}/v1", "m", retries=0, timeout=0.5)
        t0 = time.perf_counter()
        (out,) = model.generate([([], "Q?")])
        assert time.perf_counter() - t0 < 2.0
        assert isinstance(out, FailedResponse) and "0.5 s deadline" in out.error
    finally:
        srv.shutdown()
        srv.server_close()
