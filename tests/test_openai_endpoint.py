"""The OpenAI-compatible adapter against a misbehaving endpoint (issue 13): a total deadline per
request, retries with backoff, a response-body cap, no API key anywhere, failed rows that a resume
asks again, and giving up after N failures in a row. A stub server on 127.0.0.1, started here,
plays every misbehaviour; request counts are bounded and every wait is short."""

from __future__ import annotations

import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest
from _eval_fixtures import synthetic_rows, write_rows

from dyn3d.eval import evaluate
from dyn3d.eval.results import read_results
from dyn3d.models.base import FailedResponse, ModelUnavailableError
from dyn3d.models.openai_compat import OpenAIChat

KEY = "sk-test-0123456789abcdef"


def _ok(text="Answer: B"):
    return 200, json.dumps({"choices": [{"message": {"role": "assistant", "content": text}}]}).encode()


class _Stub(BaseHTTPRequestHandler):
    """Answers from ``script`` (one action per request, in order), then with ``default``."""

    protocol_version = "HTTP/1.1"
    script: list = []
    default = None
    received: list = []
    lock = threading.Lock()

    def do_POST(self):  # noqa: N802 (http.server API)
        body = json.loads(self.rfile.read(int(self.headers["Content-Length"])))
        with self.lock:
            type(self).received.append((dict(self.headers), body))
            action = type(self).script.pop(0) if type(self).script else type(self).default
        action = action or _ok()
        if callable(action):
            action = action(body)
        if action == "hangup":  # close the connection without a response (a crashed worker)
            self.close_connection = True
            return
        if action == "trickle":  # valid headers, then one byte every 0.2 s
            self.send_response(200)
            self.send_header("Content-Length", "1000")
            self.end_headers()
            try:
                for _ in range(1000):
                    self.wfile.write(b" ")
                    self.wfile.flush()
                    time.sleep(0.2)
            except OSError:
                pass  # the client hung up at its deadline
            return
        status, data, *headers = action
        self.send_response(status)
        for k, v in (headers[0] if headers else {}).items():
            self.send_header(k, v)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


@pytest.fixture
def server():
    _Stub.script, _Stub.default, _Stub.received = [], None, []
    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Stub)
    srv.daemon_threads = True
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield f"http://127.0.0.1:{srv.server_address[1]}/v1"
    srv.shutdown()
    srv.server_close()


def _model(url, **kw):
    base = dict(api_key=KEY, retries=2, backoff=0.01, max_backoff=0.05, timeout=2.0, concurrency=1)
    base.update(kw)
    return OpenAIChat(url, "m", **base)


def test_total_deadline_cuts_a_trickling_server(server):
    _Stub.default = "trickle"
    t0 = time.perf_counter()
    (out,) = _model(server, retries=0, timeout=0.6).generate([([], "Q?")])
    elapsed = time.perf_counter() - t0
    # a per-read timeout would wait 1000 × 0.2 s here: each byte arrives well within 0.6 s
    assert elapsed < 2.0, elapsed
    assert isinstance(out, FailedResponse) and "0.6 s deadline" in out.error
    assert len(_Stub.received) == 1


def test_retries_on_429_5xx_bad_json_and_missing_choices(server):
    _Stub.script = [(429, b"slow down", {"Retry-After": "0.01"}), (503, b"busy"), (200, b"{not json"),
                    (200, b'{"id": "x"}'), _ok("Answer: C")]  # fmt: skip
    (out,) = _model(server, retries=4).generate([([], "Q?")])
    assert out == "Answer: C" and not isinstance(out, FailedResponse)
    assert len(_Stub.received) == 5


def test_retries_on_a_timeout_and_a_dropped_connection(server):
    _Stub.script = ["trickle", "hangup", _ok("Answer: D")]
    t0 = time.perf_counter()
    (out,) = _model(server, retries=2, timeout=0.5).generate([([], "Q?")])
    assert out == "Answer: D" and len(_Stub.received) == 3
    assert time.perf_counter() - t0 < 3.0  # one 0.5 s deadline, not the trickle's 200 s
    _Stub.script, _Stub.received = ["hangup"] * 3, []
    (out,) = _model(server, retries=1).generate([([], "Q?")])
    assert isinstance(out, FailedResponse) and "connection failed" in out.error and len(_Stub.received) == 2


def test_other_http_errors_are_not_retried(server):
    _Stub.default = (400, b"bad request")
    (out,) = _model(server).generate([([], "Q?")])
    assert isinstance(out, FailedResponse) and "HTTP 400" in out.error
    assert len(_Stub.received) == 1


def test_response_body_cap(server):
    _Stub.default = _ok("x" * 5000)
    (out,) = _model(server, max_response_bytes=1000).generate([([], "Q?")])
    assert isinstance(out, FailedResponse) and "max_response_bytes=1000" in out.error
    assert len(_Stub.received) == 1  # an oversized body is an error row, not retried
    (ok,) = _model(server, max_response_bytes=10_000).generate([([], "Q?")])
    assert ok == "x" * 5000


def test_api_key_never_leaves_the_adapter(server, tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(3))
    # the server echoes the key in an error, then in a normal answer
    _Stub.script = [(401, f"invalid key {KEY}".encode())]
    _Stub.default = lambda body: _ok(f"Answer: A (your key is {KEY})")
    model = _model(server)
    assert _Stub.received == [] and KEY not in model.name
    evaluate(data, model, tmp_path / "o", progress=False, plots=False, batch_size=1)
    assert _Stub.received[0][0]["Authorization"] == f"Bearer {KEY}"  # it is sent, only never written
    rows = read_results(tmp_path / "o" / "results.jsonl")
    assert rows[0]["error"].count("***") == 1 and "HTTP 401" in rows[0]["error"]
    assert rows[1]["raw_response"] == "Answer: A (your key is ***)"
    for p in (tmp_path / "o").rglob("*"):
        if p.is_file():
            assert KEY.encode() not in p.read_bytes(), p


def test_failed_rows_are_recorded_and_a_resume_asks_them_again(server, tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(6))
    _Stub.script = [_ok("Answer: B"), (500, b"x"), (500, b"x"), (500, b"x")]  # question 2 fails 3 times
    s = evaluate(data, _model(server), tmp_path / "o", progress=False, plots=False, batch_size=2)
    rows = read_results(tmp_path / "o" / "results.jsonl")
    failed = [r for r in rows if r.get("error")]
    assert len(rows) == 6 and len(failed) == 1 and "HTTP 500" in failed[0]["error"]
    assert failed[0]["predicted_answer"] is None and failed[0]["is_correct"] is False
    assert s["total"] == 5 and s["failed"] == 1 and s["missing"] == 1  # not counted as answered
    n = len(_Stub.received)
    s2 = evaluate(data, _model(server), tmp_path / "o", progress=False, plots=False, batch_size=2)
    assert len(_Stub.received) == n + 1  # only the failed question is asked again
    assert s2["total"] == 6 and "failed" not in s2 and s2["missing"] == 0


def test_gives_up_after_n_consecutive_failures_keeping_rows(server, tmp_path):
    data = write_rows(tmp_path / "d", synthetic_rows(10))
    _Stub.script = [_ok(), _ok()]
    _Stub.default = (502, b"bad gateway")
    with pytest.raises(ModelUnavailableError, match=r"3 questions in a row failed.*HTTP 502.*rerun"):
        evaluate(data, _model(server, retries=1), tmp_path / "o", progress=False, plots=False,
                 batch_size=1, max_consecutive_failures=3)  # fmt: skip
    rows = read_results(tmp_path / "o" / "results.jsonl")
    assert [bool(r.get("error")) for r in rows] == [False, False, True, True, True]
    assert len(_Stub.received) == 2 + 3 * 2  # bounded: 2 answers, 3 questions × (1 + 1 retry)
    with pytest.raises(ValueError, match="max_consecutive_failures must be >= 0"):
        evaluate(data, _model(server), tmp_path / "o2", max_consecutive_failures=-1)
