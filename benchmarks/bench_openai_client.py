"""Benchmark: the urllib3 OpenAI-compatible client against the http.client transport it replaced.

    python benchmarks/bench_openai_client.py                  # 400 questions, sequential
    python benchmarks/bench_openai_client.py --n 1000 --concurrency 4

A stub endpoint on 127.0.0.1 (started here, HTTP/1.1 keep-alive, ``TCP_NODELAY`` as real servers
set it) answers every POST with a
200-byte chat completion. Both sides send the same body and parse the same answer:

* ``dyn3d``: :meth:`OpenAIChat.generate`, one question per call (urllib3 pool, its Retry policy, the
  total-deadline watchdog, the body cap, the scrubbing);
* ``http.client``: the transport of the earlier client, a new ``HTTPConnection`` per request (as it
  made one), ``json.loads`` of the body, no guards at all: a lower bound of the old cost.

The ratio is peer time / dyn3d time: above 1 means the urllib3 client is faster.
"""

from __future__ import annotations

import argparse
import http.client
import json
import statistics
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

from dyn3d.models.openai_compat import OpenAIChat

ANSWER = json.dumps({"choices": [{"message": {"role": "assistant", "content": "<answer>B</answer>" + " " * 120}}]})


class _Stub(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    # as real servers (uvicorn, vLLM) do: without it, keep-alive meets Nagle + delayed ACK (40 ms)
    disable_nagle_algorithm = True

    def do_POST(self):  # noqa: N802 (http.server API)
        self.rfile.read(int(self.headers["Content-Length"]))
        data = ANSWER.encode()
        self.send_response(200)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, *args):
        pass


def _http_client(port: int, body: bytes) -> str:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    try:
        conn.request("POST", "/v1/chat/completions", body=body, headers={"Content-Type": "application/json"})
        out = json.loads(conn.getresponse().read())
    finally:
        conn.close()
    return out["choices"][0]["message"]["content"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=400, help="questions per run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--concurrency", type=int, default=1)
    args = ap.parse_args()

    srv = ThreadingHTTPServer(("127.0.0.1", 0), _Stub)
    srv.daemon_threads = True
    threading.Thread(target=srv.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    port = srv.server_address[1]
    model = OpenAIChat(f"http://127.0.0.1:{port}/v1", "m", api_key="sk-bench-0000", retries=0,
                       concurrency=args.concurrency)  # fmt: skip
    body = json.dumps({"model": "m", "messages": [{"role": "user", "content": [{"type": "text", "text": "Q?"}]}],
                       "max_tokens": 256, "temperature": 0.0}).encode()  # fmt: skip

    def ours() -> None:
        with ThreadPoolExecutor(args.concurrency) as pool:
            outs = list(pool.map(lambda _: model.generate([([], "Q?")])[0], range(args.n)))
        assert all(o.startswith("<answer>B") for o in outs)

    def peer() -> None:
        with ThreadPoolExecutor(args.concurrency) as pool:
            outs = list(pool.map(lambda _: _http_client(port, body), range(args.n)))
        assert all(o.startswith("<answer>B") for o in outs)

    times: dict[str, list[float]] = {"dyn3d (urllib3)": [], "http.client, a connection per request": []}
    for _ in range(args.repeat):
        for name, fn in zip(times, (ours, peer)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    srv.shutdown()
    srv.server_close()
    base = min(times["dyn3d (urllib3)"])
    base_med = statistics.median(times["dyn3d (urllib3)"])
    print(f"{args.n} questions, concurrency {args.concurrency}, best / median of {args.repeat}")
    for name, ts in times.items():
        best, med = min(ts), statistics.median(ts)
        print(f"  {name:40s} {best:7.3f} s  ({1e3 * best / args.n:.2f} ms/q, median {med:.3f} s)"
              f"  ratio best {best / base:.2f}, median {med / base_med:.2f}")


if __name__ == "__main__":
    main()
