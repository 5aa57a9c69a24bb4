"""OpenAI-compatible chat endpoint (vLLM ``serve``, hosted models): frames inline as base64 JPEG.

One ``POST {base_url}/chat/completions`` per question with a single user message whose content is
one ``image_url`` part per frame (``data:image/jpeg;base64,…``) followed by the text part, greedy
decoding (``temperature`` 0) and ``max_tokens`` 256 (D3).

The HTTP side is urllib3 (connection pooling and keep-alive, TLS with certificate checks, chunked
bodies) and its :class:`~urllib3.util.Retry` policy (one retry budget, exponential backoff,
``Retry-After`` parsing). dyn3d adds only what urllib3 has no setting for. A remote endpoint
misbehaves in many ways; each request is guarded:

* **Deadline.** ``timeout`` is a total deadline per attempt (connect, headers and body together),
  not urllib3's per-socket-read timeout: a watchdog shuts the socket when it passes, so a server
  that trickles one byte a second is cut at the deadline.
* **Retries** (``retries`` after the first attempt, one budget for every cause) with urllib3's
  exponential backoff (``backoff`` × 2ⁿ, capped at ``max_backoff``; urllib3 retries the first
  failure at once); a ``Retry-After`` header (seconds or an HTTP date) is honoured within the same
  cap. Retried: HTTP 408/409/425/429/5xx, timeouts, connection errors, a body that is not JSON,
  and a JSON body without ``choices``. Redirects are not followed (the key would go with them).
* **Body cap.** A response body over ``max_response_bytes`` (default 4 MiB) is refused: at once
  when ``Content-Length`` says so, else as soon as that many bytes arrived. The body of a retried
  error response is read under the same cap (urllib3 would drain it whole).
* **Any body.** JSON nested too deeply for Python's parser, numbers too long to convert, a
  ``content`` that is no text: every body becomes a failed row with an ``error``, never an
  exception that stops the run.
* **Failures.** Once the retries are spent (or at once for another HTTP error such as 400/401, or
  an oversized body), the question's response is a :class:`~dyn3d.models.base.FailedResponse`
  whose ``error`` says why; the evaluator records a failed row and goes on.
* **Secrets.** The API key and credentials in the URL (``http://user:password@host/…``, sent as
  HTTP basic auth) never appear in a response, an error message or the model's name: every text
  that leaves the adapter is scrubbed of them, including a server's echo of them
  (:func:`scrub_url` for the URL itself).
"""

from __future__ import annotations

import base64
import heapq
import itertools
import json
import os
import socket
import threading
import time
import urllib.parse
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import urllib3
from urllib3.connection import HTTPConnection, HTTPSConnection
from urllib3.connectionpool import HTTPConnectionPool, HTTPSConnectionPool
from urllib3.exceptions import HTTPError as Urllib3Error
from urllib3.exceptions import MaxRetryError
from urllib3.util import Retry

from dyn3d.models.base import FailedResponse
from dyn3d.models.images import check_image

__all__ = ["OpenAIChat", "build_messages", "RequestFailed", "scrub_url"]

_RETRY_STATUS = frozenset({408, 409, 425, 429, 500, 502, 503, 504})
_SCRUBBED = "***"


class RequestFailed(Exception):
    """One attempt failed; ``retry`` says whether another attempt may succeed."""

    def __init__(self, message: str, *, retry: bool, response: Any = None) -> None:
        super().__init__(message)
        self.retry = retry
        self.response = response


def scrub_url(url: str) -> str:
    """``url`` with its user name and password (if any) replaced by ``***``.

    Example:
        >>> scrub_url("http://user:hunter22@10.0.0.1:8000/v1")
        'http://***@10.0.0.1:8000/v1'
        >>> scrub_url("http://127.0.0.1:8000/v1")
        'http://127.0.0.1:8000/v1'
    """
    parts = urllib.parse.urlsplit(url)
    if "@" not in parts.netloc:
        return url
    host = parts.netloc.rpartition("@")[2]
    return urllib.parse.urlunsplit(parts._replace(netloc=f"{_SCRUBBED}@{host}"))


def build_messages(frames: Sequence[str | Path], prompt: str) -> list[dict[str, Any]]:
    """Chat messages with the frames inline (image parts first, then the text).

    Each frame passes :func:`~dyn3d.models.images.check_image` first (its header: an image, not a
    decompression bomb), so what is sent is what a local model would have been allowed to decode.

    Example:
        >>> build_messages([], "Q?")
        [{'role': 'user', 'content': [{'type': 'text', 'text': 'Q?'}]}]
    """
    content: list[dict[str, Any]] = []
    for p in frames:
        data = base64.b64encode(check_image(p).read_bytes()).decode("ascii")
        content.append(
            {"type": "image_url", "image_url": {"url": f"data:image/jpeg;base64,{data}"}}
        )
    content.append({"type": "text", "text": prompt})
    return [{"role": "user", "content": content}]


# ---------------------------------------------------------------------- the total deadline

_local = threading.local()  # the deadline of the attempt this thread is making


class _Watchdog:
    """One thread for every deadline of the process: it sleeps until the earliest one and, if that
    attempt is still running, shuts its socket. (A timer thread per attempt cost more than the
    request itself on a local server.)"""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._heap: list[tuple[float, int, _Deadline]] = []
        self._seq = itertools.count()
        self._thread: threading.Thread | None = None

    def arm(self, deadline: _Deadline, conn: HTTPConnection) -> None:
        with self._cv:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="dyn3d-http-deadline", daemon=True)
                self._thread.start()
            token = next(self._seq)
            deadline.token, deadline.conn = token, conn
            heapq.heappush(self._heap, (time.monotonic() + deadline.seconds, token, deadline))
            self._cv.notify()

    def disarm(self, deadline: _Deadline) -> None:
        with self._cv:
            deadline.token, deadline.conn = None, None  # its heap entry is dropped when it comes up

    def _run(self) -> None:
        with self._cv:
            while True:
                now = time.monotonic()
                while self._heap and (self._heap[0][0] <= now or self._heap[0][2].token != self._heap[0][1]):
                    when, token, deadline = heapq.heappop(self._heap)
                    if deadline.token == token and when <= now:
                        deadline.token = None
                        deadline.cut()
                self._cv.wait(self._heap[0][0] - now if self._heap else None)


_WATCHDOG = _Watchdog()


class _Deadline:
    """The total deadline of one attempt: when it passes, the connection's socket is shut.

    urllib3's timeouts bound each socket operation; this bounds their sum. The connection classes
    below arm it when they send a request, on the thread that makes the attempt.
    """

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.expired = threading.Event()
        self.token: int | None = None
        self.conn: HTTPConnection | None = None

    def arm(self, conn: HTTPConnection) -> None:
        _WATCHDOG.arm(self, conn)

    def cut(self) -> None:  # on the watchdog thread: unblock whatever recv() the attempt waits in
        self.expired.set()
        sock = self.conn.sock if self.conn is not None else None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cancel(self) -> None:
        _WATCHDOG.disarm(self)


class _DeadlineHTTPConnection(HTTPConnection):
    def request(self, *args: Any, **kwargs: Any) -> None:
        deadline = getattr(_local, "deadline", None)
        if deadline is not None:
            deadline.arm(self)
        super().request(*args, **kwargs)


class _DeadlineHTTPSConnection(HTTPSConnection):
    def request(self, *args: Any, **kwargs: Any) -> None:
        deadline = getattr(_local, "deadline", None)
        if deadline is not None:
            deadline.arm(self)
        super().request(*args, **kwargs)


class _HTTPPool(HTTPConnectionPool):
    ConnectionCls = _DeadlineHTTPConnection


class _HTTPSPool(HTTPSConnectionPool):
    ConnectionCls = _DeadlineHTTPSConnection


class _CappedRetry(Retry):
    """urllib3's policy with ``Retry-After`` capped at ``backoff_max`` (and a bad one ignored)."""

    def get_retry_after(self, response: Any) -> float | None:
        try:
            after = super().get_retry_after(response)
        except Urllib3Error:  # InvalidHeader: neither seconds nor an HTTP date
            return None
        return None if after is None else min(max(after, 0.0), self.backoff_max)


class OpenAIChat:
    """Client of an OpenAI-compatible ``/chat/completions`` endpoint.

    Args:
        base_url: e.g. ``http://127.0.0.1:8000/v1`` (``http://user:password@host/v1`` sends the
            credentials as HTTP basic auth when no ``api_key`` is set).
        model: model name the server knows.
        max_new_tokens: ``max_tokens`` of the request (256, D3).
        api_key: bearer token; default ``$OPENAI_API_KEY`` (none sent when unset).
        retries: attempts after the first one for transient failures.
        backoff: urllib3's backoff factor in seconds (waits 0, 2×, 4×, … it; capped at ``max_backoff``).
        max_backoff: longest wait between two attempts (also caps ``Retry-After``).
        timeout: total deadline of one attempt in seconds (connect + headers + body).
        max_response_bytes: largest response body accepted (default 4 MiB).
        concurrency: requests in flight per batch.

    Example:
        >>> m = OpenAIChat("http://bob:pw-1234@127.0.0.1:8000/v1", "m", api_key="sk-secret")
        >>> m._scrub("server says: bad key sk-secret, user bob:pw-1234"), m.name
        ('server says: bad key ***, user ***', 'openai:http://***@127.0.0.1:8000/v1@m')
        >>> m.timeout, m.max_response_bytes
        (120.0, 4194304)
    """

    name = "openai"

    def __init__(
        self,
        base_url: str,
        model: str,
        *,
        max_new_tokens: int = 256,
        api_key: str | None = None,
        retries: int = 5,
        backoff: float = 1.0,
        max_backoff: float = 30.0,
        timeout: float = 120.0,
        max_response_bytes: int = 4 * 1024 * 1024,
        concurrency: int = 4,
    ) -> None:
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(
                f"OpenAIChat: base_url must start with http:// or https://, got {scrub_url(base_url)!r}"
            )
        self.api_key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY")
        parts = urllib.parse.urlsplit(base_url.rstrip("/"))
        self._userinfo = parts.netloc.rpartition("@")[0]  # "user:password", sent as basic auth
        self.base_url = self._scrub(scrub_url(base_url.rstrip("/")))
        # the real URL without its credentials (its query may hold a token: scrubbed in messages)
        self._url = urllib.parse.urlunsplit(parts._replace(netloc=parts.netloc.rpartition("@")[2]))
        self.model = model
        self.max_new_tokens = int(max_new_tokens)
        self.temperature = 0.0
        self.retries = max(0, int(retries))
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.timeout = float(timeout)
        if not self.timeout > 0:
            raise ValueError(f"OpenAIChat: timeout must be > 0 seconds, got {timeout!r}")
        self.max_response_bytes = int(max_response_bytes)
        if self.max_response_bytes < 1:
            raise ValueError(
                f"OpenAIChat: max_response_bytes must be >= 1, got {max_response_bytes!r}"
            )
        self.concurrency = max(1, int(concurrency))
        self.name = f"openai:{self.base_url}@{model}"
        self._pool = urllib3.PoolManager(
            num_pools=2, maxsize=self.concurrency, retries=False,
            timeout=urllib3.Timeout(connect=self.timeout, read=self.timeout),
        )  # fmt: skip
        self._pool.pool_classes_by_scheme = {"http": _HTTPPool, "https": _HTTPSPool}

    # ------------------------------------------------------------------ secrets

    def _secrets(self) -> set[str]:
        out = set()
        userinfo = self._userinfo
        for secret in (self.api_key, userinfo, urllib.parse.unquote(userinfo),
                       urllib.parse.unquote(userinfo.partition(":")[2])):  # fmt: skip
            # a 1-3 character "secret" is no secret, and scrubbing it would mangle ordinary words
            if secret and len(secret) >= 4:
                out |= {secret, urllib.parse.quote(secret, safe=""), urllib.parse.quote_plus(secret)}
        return out

    def _scrub(self, text: str) -> str:
        """``text`` with the API key and URL credentials (and their URL-quoted forms) as ``***``."""
        for form in sorted(self._secrets(), key=len, reverse=True):
            text = text.replace(form, _SCRUBBED)
        return text

    def _headers(self) -> dict[str, str]:
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        elif self._userinfo:
            auth = urllib.parse.unquote(self._userinfo)
            headers.update(urllib3.make_headers(basic_auth=auth))
        return headers

    def _policy(self) -> Retry:
        """urllib3's retry state of one question: the budget, the backoff and ``Retry-After``."""
        return _CappedRetry(
            total=self.retries, redirect=False, allowed_methods=None,
            status_forcelist=_RETRY_STATUS, backoff_factor=self.backoff,
            backoff_max=self.max_backoff, raise_on_status=False,
        )  # fmt: skip

    # ------------------------------------------------------------------ one attempt

    def _attempt(self, url: str, body: bytes) -> dict[str, Any]:
        """POST once under the total deadline; the parsed JSON or :class:`RequestFailed`."""
        deadline = _Deadline(self.timeout)
        _local.deadline = deadline
        resp = None
        try:
            try:
                resp = self._pool.urlopen(
                    "POST", url, body=body, headers=self._headers(), retries=False,
                    redirect=False, preload_content=False,
                )  # fmt: skip
                data = self._read_capped(resp)
            except RequestFailed:
                raise
            except (OSError, Urllib3Error) as err:
                if deadline.expired.is_set():
                    raise RequestFailed(
                        f"no complete answer within the {self.timeout:g} s deadline", retry=True
                    ) from None
                raise RequestFailed(
                    f"connection failed: {type(err).__name__}: {err}", retry=True
                ) from None
            if deadline.expired.is_set():
                raise RequestFailed(
                    f"no complete answer within the {self.timeout:g} s deadline", retry=True
                )
        finally:
            deadline.cancel()
            _local.deadline = None
            if resp is not None:
                resp.release_conn()
        if resp.status != 200:
            detail = data[:300].decode("utf-8", "replace")
            raise RequestFailed(
                f"HTTP {resp.status}: {detail}", retry=resp.status in _RETRY_STATUS, response=resp
            )
        try:
            out = json.loads(data.decode("utf-8"))
        except RecursionError:  # a body nested past Python's parser: the same body every time
            raise RequestFailed("response is JSON nested too deeply to read", retry=False) from None
        except (UnicodeDecodeError, ValueError) as err:  # ValueError: e.g. a 5000-digit number
            raise RequestFailed(
                f"response is not JSON ({str(err)[:200]}): {data[:200]!r}", retry=True
            ) from None
        if (
            not isinstance(out, dict)
            or not isinstance(out.get("choices"), list)
            or not out["choices"]
        ):
            raise RequestFailed(f"response has no 'choices': {data[:300]!r}", retry=True)
        return out

    def _read_capped(self, resp: Any) -> bytes:
        cap = self.max_response_bytes
        length = resp.headers.get("Content-Length")
        if length and length.isdigit() and int(length) > cap:
            resp.close()  # the connection is not reused: its unread body would follow
            raise RequestFailed(
                f"response body of {int(length)} bytes exceeds max_response_bytes={cap}",
                retry=False,
            )
        chunks, size = [], 0
        while True:
            chunk = resp.read1(min(65536, cap + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > cap:
                resp.close()
                raise RequestFailed(f"response body exceeds max_response_bytes={cap}", retry=False)
        return b"".join(chunks)

    # ------------------------------------------------------------------ one question

    def _post(self, payload: dict[str, Any]) -> dict[str, Any]:
        """The parsed answer, after up to ``retries`` retries; raises :class:`RequestFailed`."""
        body = json.dumps(payload).encode("utf-8")
        url = f"{self._url}/chat/completions"
        policy = self._policy()
        for attempt in range(self.retries + 1):
            try:
                return self._attempt(url, body)
            except RequestFailed as err:
                tries = f" (after {attempt + 1} tries)" if attempt else ""
                if not err.retry:
                    raise RequestFailed(f"{err}{tries}", retry=False) from None
                try:  # urllib3 counts the budget; a status is a status, anything else an error
                    if err.response is not None:
                        policy = policy.increment("POST", url, response=err.response)
                    else:
                        policy = policy.increment("POST", url, error=urllib3.exceptions.HTTPError(str(err)))
                except MaxRetryError:
                    raise RequestFailed(f"{err}{tries}", retry=False) from None
                after = policy.get_retry_after(err.response) if err.response is not None else None
                time.sleep(after if after is not None else policy.get_backoff_time())
        raise AssertionError("unreachable: the policy's budget is retries")

    def _one(self, item: tuple[Sequence[str | Path], str]) -> str:
        frames, prompt = item
        payload = {
            "model": self.model,
            "messages": build_messages(frames, prompt),
            "max_tokens": self.max_new_tokens,
            "temperature": self.temperature,
        }
        try:
            out = self._post(payload)
        except RequestFailed as err:
            return FailedResponse(self._scrub(f"{self.base_url}/chat/completions: {err}"))
        try:
            content = out["choices"][0]["message"]["content"]
            if isinstance(content, list):  # some servers return content parts
                texts = [p["text"] for p in content if isinstance(p, dict) and isinstance(p.get("text"), str)]
                if content and not texts:
                    raise TypeError("'content' parts hold no text")
                content = "".join(texts)
            if content is not None and not isinstance(content, str):
                raise TypeError(f"'content' is a {type(content).__name__}, not text")
        except (KeyError, IndexError, TypeError) as err:
            return FailedResponse(
                self._scrub(f"{self.base_url}: unexpected response ({type(err).__name__}: {str(err)[:200]})")
            )
        return self._scrub(content or "")

    def generate(self, batch: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        """One response per ``(frames, prompt)``; a :class:`FailedResponse` where a request failed."""
        if self.concurrency == 1 or len(batch) <= 1:
            return [self._one(item) for item in batch]
        with ThreadPoolExecutor(self.concurrency) as pool:
            return list(pool.map(self._one, batch))
