"""OpenAI-compatible chat endpoint (vLLM ``serve``, hosted models): frames inline as base64 JPEG.

One ``POST {base_url}/chat/completions`` per question with a single user message whose content is
one ``image_url`` part per frame (``data:image/jpeg;base64,…``) followed by the text part, greedy
decoding (``temperature`` 0) and ``max_tokens`` 256 (D3). Uses only the standard library.

A remote endpoint misbehaves in many ways; each request is guarded:

* **Deadline.** ``timeout`` is a total deadline per attempt (connect, headers and body together),
  not a per-socket-read timeout: a watchdog closes the socket when it passes, so a server that
  trickles one byte a second is cut at the deadline.
* **Retries** with exponential backoff (``backoff`` doubling up to ``max_backoff``; a
  ``Retry-After`` header is honoured within that cap) on HTTP 408/409/425/429/5xx, timeouts,
  connection errors, a body that is not JSON, and a JSON body without ``choices``.
* **Body cap.** A response body over ``max_response_bytes`` (default 4 MiB) is refused unread.
* **Failures.** Once the retries are spent (or at once for another HTTP error such as 400/401, or
  an oversized body), the question's response is a :class:`~dyn3d.models.base.FailedResponse`
  whose ``error`` says why; the evaluator records a failed row and goes on.
* **Secrets.** The API key never appears in a response, an error message or the model's name:
  every text that leaves the adapter is scrubbed of it, including a server's echo of it.
"""

from __future__ import annotations

import base64
import http.client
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

from dyn3d.models.base import FailedResponse

__all__ = ["OpenAIChat", "build_messages", "RequestFailed"]

_RETRY_STATUS = {408, 409, 425, 429, 500, 502, 503, 504}
_SCRUBBED = "***"


class RequestFailed(Exception):
    """One attempt failed; ``retry`` says whether another attempt may succeed."""

    def __init__(self, message: str, *, retry: bool, wait: float | None = None) -> None:
        super().__init__(message)
        self.retry = retry
        self.wait = wait


def build_messages(frames: Sequence[str | Path], prompt: str) -> list[dict[str, Any]]:
    """Chat messages with the frames inline (image parts first, then the text).

    Example:
        >>> build_messages([], "Q?")
        [{'role': 'user', 'content': [{'type': 'text', 'text': 'Q?'}]}]
    """
    content: list[dict[str, Any]] = []
    for p in frames:
        data = base64.b64encode(Path(p).read_bytes()).decode("ascii")
        content.append(
            {"type": "image_url", "image_url": {"url": f"data:image/jpeg;base64,{data}"}}
        )
    content.append({"type": "text", "text": prompt})
    return [{"role": "user", "content": content}]


class OpenAIChat:
    """Client of an OpenAI-compatible ``/chat/completions`` endpoint.

    Args:
        base_url: e.g. ``http://127.0.0.1:8000/v1``.
        model: model name the server knows.
        max_new_tokens: ``max_tokens`` of the request (256, D3).
        api_key: bearer token; default ``$OPENAI_API_KEY`` (none sent when unset).
        retries: attempts after the first one for transient failures.
        backoff: first wait in seconds; doubles on each retry (capped at ``max_backoff``).
        max_backoff: longest wait between two attempts (also caps ``Retry-After``).
        timeout: total deadline of one attempt in seconds (connect + headers + body).
        max_response_bytes: largest response body accepted (default 4 MiB).
        concurrency: requests in flight per batch.

    Example:
        >>> m = OpenAIChat("http://127.0.0.1:8000/v1", "m", api_key="sk-secret")
        >>> m._scrub("server says: bad key sk-secret"), m.timeout, m.max_response_bytes
        ('server says: bad key ***', 120.0, 4194304)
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
                f"OpenAIChat: base_url must start with http:// or https://, got {base_url!r}"
            )
        self.api_key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY")
        self.base_url = self._scrub(base_url.rstrip("/"))
        self._url = base_url.rstrip("/")  # the real one (may hold a token in its query)
        self.model = model
        self.max_new_tokens = int(max_new_tokens)
        self.temperature = 0.0
        self.retries = max(0, int(retries))
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.timeout = float(timeout)
        if self.timeout <= 0:
            raise ValueError(f"OpenAIChat: timeout must be > 0 seconds, got {timeout!r}")
        self.max_response_bytes = int(max_response_bytes)
        if self.max_response_bytes < 1:
            raise ValueError(
                f"OpenAIChat: max_response_bytes must be >= 1, got {max_response_bytes!r}"
            )
        self.concurrency = max(1, int(concurrency))
        self.name = f"openai:{self.base_url}@{model}"

    # ------------------------------------------------------------------ secrets

    def _scrub(self, text: str) -> str:
        """``text`` with the API key (and its URL-quoted form) replaced by ``***``."""
        key = self.api_key
        if not key or len(key) < 4:  # a 1-3 character "key" is no secret, and scrubbing it would
            return text  # mangle ordinary words of every response
        for form in {key, urllib.parse.quote(key, safe=""), urllib.parse.quote_plus(key)}:
            text = text.replace(form, _SCRUBBED)
        return text

    # ------------------------------------------------------------------ one attempt

    def _attempt(self, body: bytes) -> dict[str, Any]:
        """POST once under the total deadline; the parsed JSON or :class:`RequestFailed`."""
        url = urllib.parse.urlsplit(f"{self._url}/chat/completions")
        cls = http.client.HTTPSConnection if url.scheme == "https" else http.client.HTTPConnection
        conn = cls(url.hostname or "", url.port, timeout=self.timeout)
        expired = threading.Event()

        def cut() -> None:  # the watchdog: unblock whatever recv() is waiting, at the deadline
            expired.set()
            sock = conn.sock
            if sock is not None:
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass

        timer = threading.Timer(self.timeout, cut)
        timer.daemon = True
        headers = {"Content-Type": "application/json", "Accept": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        path = url.path + (f"?{url.query}" if url.query else "")
        timer.start()
        try:
            try:
                conn.request("POST", path, body=body, headers=headers)
                resp = conn.getresponse()
                status = resp.status
                data = self._read_capped(resp)
            except RequestFailed:
                raise
            except (OSError, http.client.HTTPException) as err:
                if expired.is_set():
                    raise RequestFailed(
                        f"no complete answer within the {self.timeout:g} s deadline", retry=True
                    ) from None
                raise RequestFailed(
                    f"connection failed: {type(err).__name__}: {err}", retry=True
                ) from None
            if expired.is_set():
                raise RequestFailed(
                    f"no complete answer within the {self.timeout:g} s deadline", retry=True
                )
        finally:
            timer.cancel()
            conn.close()
        if status != 200:
            detail = data[:300].decode("utf-8", "replace")
            wait = _retry_after(resp.getheader("Retry-After"))
            raise RequestFailed(
                f"HTTP {status}: {detail}", retry=status in _RETRY_STATUS, wait=wait
            )
        try:
            out = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise RequestFailed(
                f"response is not JSON ({err}): {data[:200]!r}", retry=True
            ) from None
        if (
            not isinstance(out, dict)
            or not isinstance(out.get("choices"), list)
            or not out["choices"]
        ):
            raise RequestFailed(f"response has no 'choices': {str(out)[:300]}", retry=True)
        return out

    def _read_capped(self, resp: http.client.HTTPResponse) -> bytes:
        cap = self.max_response_bytes
        length = resp.getheader("Content-Length")
        if length and length.isdigit() and int(length) > cap:
            raise RequestFailed(
                f"response body of {int(length)} bytes exceeds max_response_bytes={cap}",
                retry=False,
            )
        chunks, size = [], 0
        while True:
            chunk = resp.read(min(65536, cap + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
            if size > cap:
                raise RequestFailed(f"response body exceeds max_response_bytes={cap}", retry=False)
        return b"".join(chunks)

    # ------------------------------------------------------------------ one question

    def _post(self, payload: dict[str, Any]) -> dict[str, Any]:
        """The parsed answer, after up to ``retries`` retries; raises :class:`RequestFailed`."""
        body = json.dumps(payload).encode("utf-8")
        wait = self.backoff
        for attempt in range(self.retries + 1):
            try:
                return self._attempt(body)
            except RequestFailed as err:
                if not err.retry or attempt == self.retries:
                    tries = f" (after {attempt + 1} tries)" if attempt else ""
                    raise RequestFailed(f"{err}{tries}", retry=False) from None
                pause = wait if err.wait is None else min(max(err.wait, 0.0), self.max_backoff)
            time.sleep(pause)
            wait = min(wait * 2, self.max_backoff)
        raise AssertionError("unreachable")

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
        except (KeyError, IndexError, TypeError):
            return FailedResponse(
                self._scrub(f"{self.base_url}: unexpected response {str(out)[:300]}")
            )
        if isinstance(content, list):  # some servers return content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        return self._scrub(str(content or ""))

    def generate(self, batch: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        """One response per ``(frames, prompt)``; a :class:`FailedResponse` where a request failed."""
        if self.concurrency == 1 or len(batch) <= 1:
            return [self._one(item) for item in batch]
        with ThreadPoolExecutor(self.concurrency) as pool:
            return list(pool.map(self._one, batch))


def _retry_after(value: str | None) -> float | None:
    """Seconds of a ``Retry-After`` header given in seconds (an HTTP date is ignored)."""
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None
