"""A minimal client for OpenAI-compatible chat-completions endpoints (hosted APIs, vLLM, llama.cpp server).

The LLM outer loop (:mod:`flora.learning.llm_proposer`) and the VLM stage labeller
(:mod:`flora.learning.vlm_labels`) talk to a model only through :class:`ChatClient`, which does one
thing: ``POST {base_url}/chat/completions`` with ``{"model", "messages", "temperature", "n", ...}``
and returns ``choices[i].message.content`` of the reply. It uses the standard library only (no SDK
is a dependency), so any server that speaks the OpenAI chat schema works.

Configuration, by precedence (arguments first)::

    base URL   argument  >  FLORA_LLM_BASE_URL  >  OPENAI_BASE_URL      e.g. http://localhost:8000/v1
    model      argument  >  FLORA_LLM_MODEL
    API key    argument  >  FLORA_LLM_API_KEY   >  OPENAI_API_KEY       (optional; local servers need none)

:meth:`ChatClient.from_env` takes a ``prefix`` so a second model can be configured beside the first:
the VLM labeller reads ``FLORA_VLM_BASE_URL`` / ``FLORA_VLM_MODEL`` / ``FLORA_VLM_API_KEY`` and falls
back to the ``FLORA_LLM_*`` and then the ``OPENAI_*`` names. There is deliberately **no default
endpoint**: without a base URL and a model the client refuses to start, so nothing is ever sent to
a public service the user did not name.

Failure handling. Every problem surfaces as one exception type, :class:`LLMError`, whose message
says what happened (HTTP status and the server's error text, a timeout, a reply that is not the
chat schema). Transient problems — connection errors, timeouts, HTTP 408/409/429/5xx and replies
that are not JSON (a proxy cutting the body) — are retried up to ``max_retries`` times with
exponential backoff (honouring ``Retry-After`` up to ``max_backoff_s``); anything else (400, 401,
404, ...) fails at once, because repeating a bad request cannot fix it. ``timeout_s`` bounds each
attempt as a whole — connecting, waiting and reading the body — not just each socket read, so a
server that trickles bytes cannot hold the search up.

Proxies: the standard ``http_proxy`` / ``https_proxy`` / ``no_proxy`` variables apply to remote
endpoints; loopback endpoints (``localhost``, ``127.0.0.0/8``, ``::1``) are always reached directly,
so a local server (and the tests' server) is never routed through a proxy.
"""

from __future__ import annotations

import base64
import http.client
import ipaddress
import json
import math
import os
import ssl
import time
import urllib.parse
import urllib.request
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ChatClient", "ChatResponse", "LLMConfigError", "LLMError", "Message"]

Message = Mapping[str, Any]
"""One chat message: ``{"role": "system" | "user" | "assistant", "content": str | list[content part]}``."""

# HTTP statuses worth repeating: the request was fine, the server was busy, overloaded or broken.
_RETRY_STATUSES = frozenset({408, 409, 425, 429, 500, 502, 503, 504})
_MAX_REPLY_BYTES = 16 * 1024 * 1024  # a chat reply is text; anything bigger is a broken server
_READ_CHUNK = 64 * 1024
_ERROR_TEXT_CHARS = 400


class LLMError(RuntimeError):
    """A chat request that did not produce a usable reply.

    ``status`` is the HTTP status when the server answered (None for timeouts and connection
    errors), ``retryable`` whether the problem was of a kind that is retried, and ``attempts`` how
    many requests were made before giving up.
    """

    def __init__(self, message: str, *, status: int | None = None, retryable: bool = False, attempts: int = 1,
                 retry_after: float | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.retryable = retryable
        self.attempts = attempts
        self.retry_after = retry_after  # the server's Retry-After in seconds, when it sent one


class LLMConfigError(LLMError, ValueError):
    """No usable endpoint configuration (no base URL, no model, a bad URL or setting).

    Also a ValueError, so command-line front ends that report bad options catch it with the rest.
    """


@dataclass(frozen=True)
class ChatResponse:
    """The useful part of a chat-completions reply."""

    contents: tuple[str, ...]
    """``choices[i].message.content`` in choice order; a choice with no text content gives ``""``."""
    finish_reasons: tuple[str, ...]
    """``choices[i].finish_reason`` (``"stop"``, ``"length"`` when the reply was cut, ...); ``""`` if absent."""
    model: str = ""
    """The model the server says answered (may differ from the one asked for)."""
    usage: Mapping[str, Any] = field(default_factory=dict)
    """Token counts as the server reports them (``prompt_tokens``, ``completion_tokens``), if it does."""
    attempts: int = 1
    """Requests made for this reply (1 + retries)."""


def _env(names: Sequence[str], environ: Mapping[str, str]) -> str | None:
    for name in names:
        value = environ.get(name, "").strip()
        if value:
            return value
    return None


def _is_loopback(host: str) -> bool:
    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _content_text(content: object) -> str:
    """A message's text: a string as is, or the text parts of a list of content parts joined."""
    if isinstance(content, str):
        return content
    if isinstance(content, list):
        parts = [p.get("text", "") for p in content if isinstance(p, dict) and p.get("type", "text") == "text"]
        return "".join(p for p in parts if isinstance(p, str))
    return ""


class ChatClient:
    """``POST {base_url}/chat/completions`` with bounded time and bounded retries.

    ``base_url`` is the API root including any version segment (``http://localhost:8000/v1``,
    ``https://api.example.com/v1``). ``api_key``, when given, is sent as ``Authorization: Bearer``
    and never appears in ``repr`` or error messages. ``sleep`` is injectable so tests of the backoff
    do not have to wait for it.
    """

    def __init__(
        self,
        base_url: str,
        model: str,
        api_key: str | None = None,
        timeout_s: float = 120.0,
        max_retries: int = 2,
        backoff_s: float = 1.0,
        max_backoff_s: float = 30.0,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not isinstance(base_url, str) or not base_url.strip():
            raise LLMConfigError("no chat endpoint configured: pass base_url or set FLORA_LLM_BASE_URL")
        if not isinstance(model, str) or not model.strip():
            raise LLMConfigError("no model configured: pass model or set FLORA_LLM_MODEL")
        parsed = urllib.parse.urlsplit(base_url.strip())
        if parsed.scheme not in ("http", "https") or not parsed.hostname:
            raise LLMConfigError(f"base_url must be an http(s) URL with a host, got {base_url!r}")
        if not (math.isfinite(timeout_s) and timeout_s > 0):
            raise LLMConfigError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        if int(max_retries) != max_retries or max_retries < 0:
            raise LLMConfigError(f"max_retries must be an integer >= 0, got {max_retries!r}")
        if not (backoff_s >= 0 and max_backoff_s >= 0):
            raise LLMConfigError("backoff_s and max_backoff_s must be >= 0")
        self.base_url = base_url.strip().rstrip("/")
        self.model = model.strip()
        self.timeout_s = float(timeout_s)
        self.max_retries = int(max_retries)
        self.backoff_s = float(backoff_s)
        self.max_backoff_s = float(max_backoff_s)
        self._api_key = api_key.strip() if api_key else None
        self._sleep = sleep
        self.url = f"{self.base_url}/chat/completions"
        self._parts = parsed
        self._proxy = _proxy_for(parsed)
        self.requests_made = 0  # every HTTP attempt, for reports

    @classmethod
    def from_env(
        cls,
        base_url: str | None = None,
        model: str | None = None,
        api_key: str | None = None,
        *,
        prefix: str = "FLORA_LLM",
        environ: Mapping[str, str] | None = None,
        timeout_s: float = 120.0,
        max_retries: int = 2,
        backoff_s: float = 1.0,
    ) -> ChatClient:
        """A client configured from arguments, else ``{prefix}_*`` variables, else the fallbacks.

        Lookup order for each setting: the argument; ``{prefix}_BASE_URL`` / ``_MODEL`` / ``_API_KEY``;
        for any other prefix than ``FLORA_LLM`` the ``FLORA_LLM_*`` names; then ``OPENAI_BASE_URL`` /
        ``OPENAI_API_KEY`` (the names the OpenAI SDK uses; there is no model fallback). LLMError when
        no base URL or no model is found.
        """
        env = os.environ if environ is None else environ
        prefixes = [prefix] + (["FLORA_LLM"] if prefix != "FLORA_LLM" else [])
        url = base_url or _env([f"{p}_BASE_URL" for p in prefixes] + ["OPENAI_BASE_URL"], env)
        name = model or _env([f"{p}_MODEL" for p in prefixes], env)
        key = api_key or _env([f"{p}_API_KEY" for p in prefixes] + ["OPENAI_API_KEY"], env)
        if not url:
            raise LLMConfigError(f"no chat endpoint configured: pass a base URL or set {prefix}_BASE_URL "
                           "(e.g. http://localhost:8000/v1 for a local vLLM or llama.cpp server)")
        if not name:
            raise LLMConfigError(f"no model configured: pass a model name or set {prefix}_MODEL")
        return cls(url, name, key, timeout_s=timeout_s, max_retries=max_retries, backoff_s=backoff_s)

    def __repr__(self) -> str:
        key = "set" if self._api_key else "none"
        return f"ChatClient(url={self.url!r}, model={self.model!r}, api_key={key}, timeout_s={self.timeout_s:g})"

    def chat(
        self,
        messages: Sequence[Message],
        *,
        temperature: float = 0.7,
        n: int = 1,
        max_tokens: int | None = None,
        extra: Mapping[str, Any] | None = None,
    ) -> ChatResponse:
        """One chat completion: ``n`` sampled replies to ``messages`` (servers may return fewer).

        ``extra`` is merged into the request body for server-specific options (``top_p``, ``seed``,
        ``response_format``, ...). Raises :class:`LLMError` after the bounded retries.
        """
        if not messages:
            raise LLMError("chat needs at least one message")
        if n < 1:
            raise LLMError(f"n must be >= 1, got {n}")
        body: dict[str, Any] = {"model": self.model, "messages": list(messages), "temperature": float(temperature),
                                "n": int(n), "stream": False}
        if max_tokens is not None:
            body["max_tokens"] = int(max_tokens)
        if extra:
            body.update(extra)
        payload = json.dumps(body).encode("utf-8")
        attempt = 0
        while True:
            attempt += 1
            try:
                response = self._post_once(payload)
            except LLMError as exc:
                if not exc.retryable or attempt > self.max_retries:
                    suffix = f" (gave up after {attempt} attempts)" if attempt > 1 else ""
                    raise LLMError(f"{exc}{suffix}", status=exc.status, retryable=exc.retryable,
                                   attempts=attempt) from exc
                self._sleep(self._delay(attempt, exc.retry_after))
                continue
            return ChatResponse(response.contents, response.finish_reasons, response.model, response.usage, attempt)

    def _delay(self, attempt: int, retry_after: float | None) -> float:
        """Exponential backoff (backoff_s, 2·backoff_s, 4·backoff_s, ...), or the server's Retry-After, capped."""
        delay = self.backoff_s * 2 ** (attempt - 1) if retry_after is None else retry_after
        return max(0.0, min(delay, self.max_backoff_s))

    def _post_once(self, payload: bytes) -> ChatResponse:
        headers = {"Content-Type": "application/json", "Accept": "application/json",
                   "Content-Length": str(len(payload))}
        if self._api_key:
            headers["Authorization"] = f"Bearer {self._api_key}"
        deadline = time.monotonic() + self.timeout_s
        self.requests_made += 1
        conn, path = self._connection(headers)
        try:
            conn.request("POST", path, body=payload, headers=headers)
            reply = conn.getresponse()
            raw = self._read_bounded(conn, reply, deadline)
            status = reply.status
            retry_after = _retry_after(reply.getheader("Retry-After"))
        except TimeoutError:  # socket.timeout is TimeoutError since Python 3.10
            raise LLMError(f"no reply from {self.url} within {self.timeout_s:g} s", retryable=True) from None
        except ssl.SSLCertVerificationError as exc:  # a certificate problem does not go away by asking again
            raise LLMError(f"TLS certificate of {self.url} not accepted: {exc.verify_message}") from None
        except (OSError, http.client.HTTPException) as exc:  # refused, reset mid-reply, protocol errors
            raise LLMError(f"connection to {self.url} failed: {exc!r}", retryable=True) from None
        finally:
            conn.close()
        if not 200 <= status < 300:
            raise self._http_error(status, raw, retry_after)
        return self._parse(raw)

    def _connection(self, headers: dict[str, str]) -> tuple[http.client.HTTPConnection, str]:
        """A connection to the endpoint (or to its proxy) and the request path to send."""
        parts = self._parts
        target_port = parts.port or (443 if parts.scheme == "https" else 80)
        path = (parts.path.rstrip("/") or "") + "/chat/completions"
        proxy = self._proxy
        if proxy is None:
            cls = http.client.HTTPSConnection if parts.scheme == "https" else http.client.HTTPConnection
            return cls(parts.hostname, target_port, timeout=self.timeout_s), path
        proxy_auth = _proxy_authorization(proxy)
        proxy_port = proxy.port or 80
        if parts.scheme == "https":  # TLS to the endpoint inside a CONNECT tunnel through the proxy
            conn = http.client.HTTPSConnection(proxy.hostname, proxy_port, timeout=self.timeout_s)
            conn.set_tunnel(parts.hostname, target_port,
                            headers={"Proxy-Authorization": proxy_auth} if proxy_auth else None)
            return conn, path
        # Plain HTTP through a forward proxy: the absolute URL goes in the request line.
        if proxy_auth:
            headers["Proxy-Authorization"] = proxy_auth
        return http.client.HTTPConnection(proxy.hostname, proxy_port, timeout=self.timeout_s), self.url

    def _read_bounded(self, conn: http.client.HTTPConnection, reply: http.client.HTTPResponse,
                      deadline: float) -> bytes:
        """The reply body, read so that the whole attempt, not each socket read, is bounded by the timeout.

        ``read1`` makes at most one socket read per call, and before each the socket's timeout is
        shrunk to what is left of the attempt's budget.
        """
        chunks: list[bytes] = []
        size = 0
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError
            if conn.sock is not None:
                conn.sock.settimeout(remaining)
            chunk = reply.read1(_READ_CHUNK)
            if not chunk:
                return b"".join(chunks)
            size += len(chunk)
            if size > _MAX_REPLY_BYTES:
                raise LLMError(f"reply from {self.url} exceeds {_MAX_REPLY_BYTES} bytes")
            chunks.append(chunk)

    def _http_error(self, status: int, raw: bytes, retry_after: float | None) -> LLMError:
        text = raw[: _ERROR_TEXT_CHARS * 4].decode("utf-8", "replace")
        try:  # the OpenAI schema nests the message as {"error": {"message": ...}}
            parsed = json.loads(text)
            if isinstance(parsed, dict) and isinstance(parsed.get("error"), dict):
                text = str(parsed["error"].get("message", text))
            elif isinstance(parsed, dict) and isinstance(parsed.get("error"), str):
                text = parsed["error"]
        except ValueError:
            pass
        text = " ".join(text.split())[:_ERROR_TEXT_CHARS]
        return LLMError(f"HTTP {status} from {self.url}" + (f": {text}" if text else ""), status=status,
                        retryable=status in _RETRY_STATUSES, retry_after=retry_after)

    def _parse(self, raw: bytes) -> ChatResponse:
        try:
            data = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            snippet = " ".join(raw[:120].decode("utf-8", "replace").split())
            raise LLMError(f"reply from {self.url} is not JSON: {snippet!r}", retryable=True) from None
        if not isinstance(data, dict):
            raise LLMError(f"reply from {self.url} is not a chat completion (a JSON {type(data).__name__})")
        if "error" in data and "choices" not in data:  # some servers answer 200 with an error object
            err = data["error"]
            message = err.get("message", err) if isinstance(err, dict) else err
            raise LLMError(f"{self.url} returned an error: {str(message)[:_ERROR_TEXT_CHARS]}", retryable=True)
        choices = data.get("choices")
        if not isinstance(choices, list) or not choices:
            raise LLMError(f"reply from {self.url} has no choices (keys: {sorted(data)[:8]})")
        contents, reasons = [], []
        for choice in choices:
            message = choice.get("message") if isinstance(choice, dict) else None
            if not isinstance(message, dict):
                raise LLMError(f"reply from {self.url}: a choice has no message object")
            contents.append(_content_text(message.get("content")))
            reason = choice.get("finish_reason")
            reasons.append(reason if isinstance(reason, str) else "")
        usage = data.get("usage") if isinstance(data.get("usage"), dict) else {}
        model = data.get("model") if isinstance(data.get("model"), str) else ""
        return ChatResponse(tuple(contents), tuple(reasons), model, usage)


def _retry_after(value: str | None) -> float | None:
    """Retry-After in seconds when given as a number (the HTTP-date form is rare for APIs; ignored)."""
    if not value:
        return None
    try:
        seconds = float(value.strip())
    except ValueError:
        return None
    return seconds if math.isfinite(seconds) and seconds >= 0 else None


def _proxy_for(target: urllib.parse.SplitResult) -> urllib.parse.SplitResult | None:
    """The proxy the standard ``*_proxy`` / ``no_proxy`` variables name for ``target``; None for loopback."""
    host = target.hostname or ""
    if _is_loopback(host) or urllib.request.proxy_bypass(host):
        return None
    proxy = urllib.request.getproxies().get(target.scheme)
    if not proxy:
        return None
    parsed = urllib.parse.urlsplit(proxy if "://" in proxy else f"http://{proxy}")
    return parsed if parsed.hostname else None


def _proxy_authorization(proxy: urllib.parse.SplitResult) -> str | None:
    if proxy.username is None:
        return None
    user = urllib.parse.unquote(proxy.username)
    password = urllib.parse.unquote(proxy.password or "")
    return "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode("ascii")
