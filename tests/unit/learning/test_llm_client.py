"""The OpenAI-compatible chat client against a real HTTP server on 127.0.0.1: replies, errors, retries, timeouts.

:class:`FakeChatServer` is also what the LLM proposer and VLM labeller tests talk to: a
``ThreadingHTTPServer`` on an ephemeral loopback port that answers ``POST /v1/chat/completions``
from a script and records every request, so the real client code (sockets, HTTP, JSON) runs.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import pytest

from flora.learning.llm_client import ChatClient, LLMError


@dataclass
class Reply:
    """What the fake server sends for one request."""

    status: int = 200
    body: bytes | str | dict | None = None  # dict → JSON; None → a chat completion of ``contents``
    contents: tuple[str, ...] = ("ok",)
    delay_s: float = 0.0  # wait before answering (a slow or hung server)
    drip_s: float = 0.0  # send the body one byte per drip_s (a server that trickles)
    headers: dict[str, str] = field(default_factory=dict)


def completion(*contents: str, finish: str = "stop") -> dict:
    return {"id": "cmpl-1", "object": "chat.completion", "model": "fake-model",
            "choices": [{"index": i, "message": {"role": "assistant", "content": c}, "finish_reason": finish}
                        for i, c in enumerate(contents)],
            "usage": {"prompt_tokens": 10, "completion_tokens": 5}}


Script = Callable[[dict, int], Reply]
"""(request body, 0-based request number) → the reply; or use a list of replies served in order."""


class FakeChatServer:
    """An OpenAI-compatible endpoint on 127.0.0.1 (ephemeral port) answering from a script."""

    def __init__(self, script: Script | list[Reply]) -> None:
        self.requests: list[dict] = []
        self.headers: list[dict[str, str]] = []
        self.paths: list[str] = []
        self._script = script
        self._lock = threading.Lock()
        self._closing = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # keep test output clean
                pass

            def do_POST(self) -> None:
                length = int(self.headers.get("Content-Length", "0"))
                body = json.loads(self.rfile.read(length) or b"{}")
                with server._lock:
                    index = len(server.requests)
                    server.requests.append(body)
                    server.headers.append(dict(self.headers))
                    server.paths.append(self.path)
                reply = server._reply(body, index)
                if reply.delay_s:
                    server._closing.wait(reply.delay_s)  # woken early when the test ends
                if reply.body is None:
                    payload = json.dumps(completion(*reply.contents)).encode()
                elif isinstance(reply.body, dict):
                    payload = json.dumps(reply.body).encode()
                else:
                    payload = reply.body.encode() if isinstance(reply.body, str) else reply.body
                try:
                    self.send_response(reply.status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(payload)))
                    for k, v in reply.headers.items():
                        self.send_header(k, v)
                    self.end_headers()
                    if not reply.drip_s:
                        self.wfile.write(payload)
                    for i in range(len(payload) if reply.drip_s else 0):
                        if server._closing.wait(reply.drip_s):
                            break
                        self.wfile.write(payload[i : i + 1])
                        self.wfile.flush()
                except OSError:  # the client gave up (timeout) and closed the socket
                    pass

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        # A short poll interval so that shutdown (and so each test) does not wait half a second.
        self._thread = threading.Thread(target=self._httpd.serve_forever, kwargs={"poll_interval": 0.02},
                                        daemon=True)

    def _reply(self, body: dict, index: int) -> Reply:
        if callable(self._script):
            return self._script(body, index)
        return self._script[min(index, len(self._script) - 1)]

    @property
    def base_url(self) -> str:
        host, port = self._httpd.server_address[:2]
        return f"http://{host}:{port}/v1"

    def client(self, **kwargs: Any) -> ChatClient:
        options = {"timeout_s": 5.0, "max_retries": 2, "backoff_s": 0.01, "model": "fake-model"}
        options.update(kwargs)
        return ChatClient(self.base_url, **options)

    def __enter__(self) -> FakeChatServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._closing.set()
        self._httpd.shutdown()
        self._httpd.server_close()
        self._thread.join(timeout=5)


def test_posts_the_openai_schema_and_reads_every_choice() -> None:
    with FakeChatServer([Reply(body=completion("first", "second"))]) as server:
        client = server.client(api_key="sk-test")
        response = client.chat([{"role": "user", "content": "hi"}], temperature=0.3, n=2, max_tokens=50,
                               extra={"seed": 7})
    assert response.contents == ("first", "second")
    assert response.finish_reasons == ("stop", "stop")
    assert response.model == "fake-model" and response.attempts == 1
    assert response.usage["completion_tokens"] == 5
    body = server.requests[0]
    assert server.paths == ["/v1/chat/completions"]
    assert body["model"] == "fake-model" and body["messages"] == [{"role": "user", "content": "hi"}]
    assert body["temperature"] == 0.3 and body["n"] == 2 and body["max_tokens"] == 50 and body["seed"] == 7
    assert server.headers[0]["Authorization"] == "Bearer sk-test"
    assert "sk-test" not in repr(client)


def test_no_key_means_no_authorization_header_and_content_parts_are_joined() -> None:
    parts = {"choices": [{"message": {"content": [{"type": "text", "text": "a"}, {"type": "text", "text": "b"}]}},
                         {"message": {"content": None}}]}
    with FakeChatServer([Reply(body=parts)]) as server:
        response = server.client().chat([{"role": "user", "content": "x"}])
    assert "Authorization" not in server.headers[0]
    assert response.contents == ("ab", "")
    assert response.finish_reasons == ("", "")


@pytest.mark.parametrize("status", [500, 429, 503])
def test_transient_http_errors_are_retried_with_backoff(status: int) -> None:
    sleeps: list[float] = []
    replies = [Reply(status=status, body={"error": {"message": "busy"}}), Reply(status=status, body="oops"),
               Reply(contents=("finally",))]
    with FakeChatServer(replies) as server:
        client = server.client(max_retries=2, backoff_s=0.5, sleep=sleeps.append)
        response = client.chat([{"role": "user", "content": "x"}])
    assert response.contents == ("finally",) and response.attempts == 3
    assert len(server.requests) == 3
    assert sleeps == [0.5, 1.0]  # exponential


def test_retry_after_is_honoured_and_capped() -> None:
    sleeps: list[float] = []
    replies = [Reply(status=429, headers={"Retry-After": "3"}), Reply(status=429, headers={"Retry-After": "999"}),
               Reply()]
    with FakeChatServer(replies) as server:
        server.client(max_retries=2, max_backoff_s=10.0, sleep=sleeps.append).chat([{"role": "user", "content": "x"}])
    assert sleeps == [3.0, 10.0]


def test_retries_are_bounded_and_the_error_says_what_happened() -> None:
    with FakeChatServer([Reply(status=500, body={"error": {"message": "model crashed"}})]) as server:
        client = server.client(max_retries=2)
        with pytest.raises(LLMError, match=r"HTTP 500.*model crashed.*gave up after 3 attempts") as info:
            client.chat([{"role": "user", "content": "x"}])
    assert len(server.requests) == 3
    assert info.value.status == 500 and info.value.attempts == 3 and info.value.retryable


@pytest.mark.parametrize("status", [400, 401, 404])
def test_client_errors_are_not_retried(status: int) -> None:
    server = FakeChatServer([Reply(status=status, body={"error": {"message": "bad request"}})])
    with server, pytest.raises(LLMError, match=f"HTTP {status}") as info:
        server.client(max_retries=3).chat([{"role": "user", "content": "x"}])
    assert len(server.requests) == 1 and not info.value.retryable


@pytest.mark.parametrize("body", ["<html>502 Bad Gateway</html>", {"choices": []}, {"result": "x"},
                                  {"choices": [{"text": "legacy completion"}]}, [1, 2]])
def test_malformed_replies_raise_llm_error(body: Any) -> None:
    server = FakeChatServer([Reply(body=json.dumps(body) if isinstance(body, list) else body)])
    with server, pytest.raises(LLMError):
        server.client(max_retries=1).chat([{"role": "user", "content": "x"}])


def test_a_non_json_body_is_retried_then_succeeds() -> None:
    with FakeChatServer([Reply(body="{truncated"), Reply(contents=("fine",))]) as server:
        response = server.client(max_retries=1).chat([{"role": "user", "content": "x"}])
    assert response.contents == ("fine",) and len(server.requests) == 2


def test_a_hung_server_times_out_and_each_attempt_is_bounded() -> None:
    with FakeChatServer([Reply(delay_s=30.0)]) as server:
        client = server.client(timeout_s=0.5, max_retries=1)
        start = time.monotonic()
        with pytest.raises(LLMError, match=r"no reply .* within 0\.5 s") as info:
            client.chat([{"role": "user", "content": "x"}])
        elapsed = time.monotonic() - start
    assert len(server.requests) == 2 and info.value.attempts == 2 and info.value.status is None
    assert elapsed < 20.0  # generous: two 0.5 s attempts, far below the server's 30 s hang


def test_a_slow_attempt_is_retried_and_a_fast_one_succeeds() -> None:
    with FakeChatServer([Reply(delay_s=30.0), Reply(contents=("quick",))]) as server:
        response = server.client(timeout_s=0.5, max_retries=1).chat([{"role": "user", "content": "x"}])
    assert response.contents == ("quick",) and response.attempts == 2


def test_a_trickling_server_cannot_stretch_an_attempt_past_its_timeout() -> None:
    # Each byte arrives well within the timeout, but the whole body would take ~20 s.
    with FakeChatServer([Reply(body=completion("x" * 200), drip_s=0.05)]) as server:
        start = time.monotonic()
        with pytest.raises(LLMError, match=r"within 0\.5 s"):
            server.client(timeout_s=0.5, max_retries=0).chat([{"role": "user", "content": "x"}])
        assert time.monotonic() - start < 10.0  # generous bound: far below the ~20 s the body needs


def test_an_unreachable_endpoint_is_an_llm_error() -> None:
    with FakeChatServer([Reply()]) as server:
        url = server.base_url
    client = ChatClient(url, "m", timeout_s=2.0, max_retries=1, backoff_s=0.0)  # the port is closed now
    with pytest.raises(LLMError, match=r"failed|no reply"):
        client.chat([{"role": "user", "content": "x"}])


def test_configuration_from_arguments_then_environment_with_fallbacks() -> None:
    env = {"FLORA_LLM_BASE_URL": "http://127.0.0.1:9/v1/", "FLORA_LLM_MODEL": "m1", "OPENAI_API_KEY": "k0"}
    client = ChatClient.from_env(environ=env)
    assert client.url == "http://127.0.0.1:9/v1/chat/completions" and client.model == "m1"
    assert client._api_key == "k0"  # OPENAI_API_KEY is the fallback key
    client = ChatClient.from_env(model="m2", api_key="k2", environ=env)
    assert client.model == "m2" and client._api_key == "k2"
    # A second model (the VLM) has its own prefix and falls back to FLORA_LLM_*, then OPENAI_*.
    vlm = ChatClient.from_env(prefix="FLORA_VLM", environ={**env, "FLORA_VLM_MODEL": "vision"})
    assert vlm.model == "vision" and vlm.url.startswith("http://127.0.0.1:9/")
    openai_only = ChatClient.from_env(environ={"OPENAI_BASE_URL": "http://localhost:1/v1", "FLORA_LLM_MODEL": "m"})
    assert openai_only.url == "http://localhost:1/v1/chat/completions"


@pytest.mark.parametrize("env", [{}, {"FLORA_LLM_MODEL": "m"}, {"FLORA_LLM_BASE_URL": "http://127.0.0.1:9/v1"}])
def test_there_is_no_default_endpoint_or_model(env: dict) -> None:
    with pytest.raises(LLMError, match=r"no (chat endpoint|model) configured"):
        ChatClient.from_env(environ=env)


@pytest.mark.parametrize("url", ["ftp://x/v1", "127.0.0.1:8000", "http:///v1"])
def test_bad_urls_are_refused(url: str) -> None:
    with pytest.raises(LLMError, match="http"):
        ChatClient(url, "m")
