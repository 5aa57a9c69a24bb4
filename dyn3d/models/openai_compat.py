"""OpenAI-compatible chat endpoint (vLLM ``serve``, hosted models): frames inline as base64 JPEG.

One ``POST {base_url}/chat/completions`` per question with a single user message whose content is
one ``image_url`` part per frame (``data:image/jpeg;base64,…``) followed by the text part, greedy
decoding (``temperature`` 0) and ``max_tokens`` 256 (D3). Transient failures (HTTP 408/409/429/5xx,
connection errors, timeouts) are retried with exponential backoff; other HTTP errors raise at once.
Uses only the standard library.
"""

from __future__ import annotations

import base64
import json
import os
import time
import urllib.error
import urllib.request
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

__all__ = ["OpenAIChat", "build_messages"]

_RETRY_STATUS = {408, 409, 425, 429, 500, 502, 503, 504}


def build_messages(frames: Sequence[str | Path], prompt: str) -> list[dict[str, Any]]:
    """Chat messages with the frames inline (image parts first, then the text).

    Example:
        >>> build_messages([], "Q?")
        [{'role': 'user', 'content': [{'type': 'text', 'text': 'Q?'}]}]
    """
    content: list[dict[str, Any]] = []
    for p in frames:
        data = base64.b64encode(Path(p).read_bytes()).decode("ascii")
        content.append({"type": "image_url", "image_url": {"url": f"data:image/jpeg;base64,{data}"}})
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
        timeout: socket timeout per request, seconds.
        concurrency: requests in flight per batch.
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
        concurrency: int = 4,
    ) -> None:
        if not base_url.startswith(("http://", "https://")):
            raise ValueError(f"OpenAIChat: base_url must start with http:// or https://, got {base_url!r}")
        self.base_url = base_url.rstrip("/")
        self.model = model
        self.max_new_tokens = int(max_new_tokens)
        self.api_key = api_key if api_key is not None else os.environ.get("OPENAI_API_KEY")
        self.retries = int(retries)
        self.backoff = float(backoff)
        self.max_backoff = float(max_backoff)
        self.timeout = float(timeout)
        self.concurrency = max(1, int(concurrency))
        self.name = f"openai:{self.base_url}@{model}"

    def _post(self, payload: dict[str, Any]) -> dict[str, Any]:
        body = json.dumps(payload).encode("utf-8")
        headers = {"Content-Type": "application/json"}
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        url = f"{self.base_url}/chat/completions"
        wait = self.backoff
        for attempt in range(self.retries + 1):
            try:
                req = urllib.request.Request(url, data=body, headers=headers, method="POST")
                with urllib.request.urlopen(req, timeout=self.timeout) as resp:
                    return json.loads(resp.read().decode("utf-8"))
            except urllib.error.HTTPError as err:
                if err.code not in _RETRY_STATUS or attempt == self.retries:
                    detail = err.read().decode("utf-8", "replace")[:500]
                    raise RuntimeError(f"OpenAIChat: {url} answered HTTP {err.code}: {detail}") from err
            except (urllib.error.URLError, TimeoutError, ConnectionError) as err:
                if attempt == self.retries:
                    raise RuntimeError(f"OpenAIChat: {url} unreachable after {attempt + 1} tries: {err}") from err
            time.sleep(wait)
            wait = min(wait * 2, self.max_backoff)
        raise AssertionError("unreachable")

    def _one(self, item: tuple[Sequence[str | Path], str]) -> str:
        frames, prompt = item
        payload = {
            "model": self.model,
            "messages": build_messages(frames, prompt),
            "max_tokens": self.max_new_tokens,
            "temperature": 0.0,
        }
        out = self._post(payload)
        try:
            content = out["choices"][0]["message"]["content"]
        except (KeyError, IndexError, TypeError) as err:
            raise RuntimeError(f"OpenAIChat: unexpected response {str(out)[:300]}") from err
        if isinstance(content, list):  # some servers return content parts
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        return content or ""

    def generate(self, batch: Sequence[tuple[Sequence[str | Path], str]]) -> list[str]:
        if self.concurrency == 1 or len(batch) <= 1:
            return [self._one(item) for item in batch]
        with ThreadPoolExecutor(self.concurrency) as pool:
            return list(pool.map(self._one, batch))
