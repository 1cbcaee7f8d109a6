"""Request bodies are read only after the key, and held to their bounds: size, bytes in flight
across the process, time.

The first test runs against a real uvicorn over a socket, for every operation of the OpenAPI
document that takes a body: a request that announces a large body and sends a little of it is
answered 401 without the rest being sent, with no key and with an unknown one. The others drive
`BodyLimits` directly with hand-made ASGI messages, so that concurrency and time are exact.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Awaitable, Callable
from typing import Any
from urllib.parse import urlsplit

import pytest
from starlette.types import Message, Receive, Scope, Send

from app.body_limits import BodyLimits
from app.main import create_app
from tests.app.conftest import LiveServer

#: A value each path parameter accepts (the resource need not exist: the key is refused first).
PATH_VALUES = {
    "vehicle_id": "VIN-0001",
    "prior_id": "pr_" + "0" * 32,
    "calibration_id": "cal_" + "0" * 32,
    "job_id": "b_" + "0" * 32,
    "quote_id": "q_" + "0" * 32,
}


def operations_with_a_body() -> list[tuple[str, str, str]]:
    """(method, path, media type) of every operation that takes a request body."""
    document = create_app().openapi()
    found = []
    for template, item in document["paths"].items():
        for method, operation in item.items():
            body = operation.get("requestBody")
            if body is not None:
                path = template.format(**PATH_VALUES)
                found.append((method.upper(), path, next(iter(body["content"]))))
    return sorted(found)


OPERATIONS = operations_with_a_body()


def test_the_table_has_every_body_route() -> None:
    """The guard below covers later routes by itself; this says it found today's."""
    assert {(method, path.split("/")[2]) for method, path, _ in OPERATIONS} >= {
        ("POST", "vehicles"),
        ("POST", "quotes"),
        ("POST", "batches"),
        ("POST", "priors"),
        ("POST", "calibrations"),
        ("PATCH", "tenant"),
        ("POST", "model"),
    }


@pytest.mark.parametrize("authorization", [None, "Bearer rpk_not-a-key-of-any-tenant-0000000"])
@pytest.mark.parametrize(("method", "path", "media"), OPERATIONS)
def test_a_request_without_a_known_key_is_a_401_before_its_body_is_read(
    live_server: LiveServer, method: str, path: str, media: str, authorization: str | None
) -> None:
    """32 MB announced, 1 KB sent: the answer comes without the rest (the socket's timeout
    only keeps a regression from hanging the suite; today's answer takes milliseconds)."""
    address = urlsplit(live_server.url)
    head = [
        f"{method} {path} HTTP/1.1",
        f"Host: {address.netloc}",
        f"Content-Type: {media}",
        f"Content-Length: {32 * 1024 * 1024}",
    ]
    if authorization is not None:
        head.append(f"Authorization: {authorization}")
    with socket.create_connection((address.hostname, address.port), timeout=20) as connection:
        connection.sendall(("\r\n".join(head) + "\r\n\r\n").encode() + b"{" + b" " * 1023)
        answer = b""
        while b"\r\n\r\n" not in answer:
            chunk = connection.recv(65536)
            assert chunk, f"connection closed with {answer!r}"
            answer += chunk
    status_line = answer.split(b"\r\n", 1)[0]
    assert status_line.split()[1] == b"401", answer


# --- BodyLimits, driven directly ---------------------------------------------------------


def http_scope(path: str = "/v1/priors", content_length: int | None = None) -> Scope:
    headers = [] if content_length is None else [(b"content-length", str(content_length).encode())]
    return {"type": "http", "method": "POST", "path": path, "headers": headers}


class Client:
    """One request's side of the ASGI exchange: the chunks it sends, and what it got back."""

    def __init__(self, chunks: list[bytes], *, stall: bool = False) -> None:
        self.queue: asyncio.Queue[Message] = asyncio.Queue()
        for index, chunk in enumerate(chunks):
            more = index < len(chunks) - 1 or stall
            self.queue.put_nowait({"type": "http.request", "body": chunk, "more_body": more})
        self.sent: list[Message] = []

    async def receive(self) -> Message:
        return await self.queue.get()

    async def send(self, message: Message) -> None:
        self.sent.append(message)

    @property
    def status(self) -> int:
        return int(self.sent[0]["status"])

    @property
    def problem(self) -> dict[str, Any]:
        body: dict[str, Any] = json.loads(self.sent[1]["body"])
        return body

    def header(self, name: bytes) -> bytes | None:
        return dict(self.sent[0]["headers"]).get(name)


def reading_app(
    hold: asyncio.Event | None = None, seen: list[str] | None = None
) -> Callable[[Scope, Receive, Send], Awaitable[None]]:
    """An app that reads its whole body, then (if `hold`) waits before answering 200."""

    async def app(scope: Scope, receive: Receive, send: Send) -> None:
        while True:
            message = await receive()
            if seen is not None:
                seen.append(message["type"])
            if message["type"] == "http.disconnect":
                return
            if not message.get("more_body"):
                break
        if hold is not None:
            await hold.wait()
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await send({"type": "http.response.body", "body": b"ok"})

    return app


def limits(app: Any, **overrides: Any) -> BodyLimits:
    options: dict[str, Any] = {
        "max_bytes": 10_000,
        "in_flight_bytes": 1_000,
        "read_timeout_s": 5.0,
        "streamed_path": "/v1/batches",
    }
    return BodyLimits(app, **{**options, **overrides})


@pytest.mark.parametrize("announced", [True, False])
def test_bodies_in_flight_are_bounded_across_requests_until_they_end(announced: bool) -> None:
    """Two bodies of 600 bytes under a budget of 1,000: the second is a 503 while the first
    is held, and a third once the first has ended is served (its bytes were given back)."""

    async def scenario() -> tuple[Client, Client, Client, int]:
        hold = asyncio.Event()
        middleware = limits(reading_app(hold))
        length = 600 if announced else None
        first = Client([b"a" * 300, b"a" * 300])
        running = asyncio.create_task(
            middleware(http_scope(content_length=length), first.receive, first.send)
        )
        await asyncio.sleep(0.01)  # the first holds its 600 bytes
        second = Client([b"b" * 300, b"b" * 300])
        await middleware(http_scope(content_length=length), second.receive, second.send)
        hold.set()
        await running
        third = Client([b"c" * 600])
        await middleware(http_scope(content_length=length), third.receive, third.send)
        return first, second, third, middleware.in_flight.held

    first, second, third, held = asyncio.run(scenario())
    assert (first.status, second.status, third.status) == (200, 503, 200)
    assert second.problem["type"].endswith("/limit-exceeded")
    assert (second.problem["field"], second.problem["limit"]) == ("body", 1_000)
    assert second.header(b"retry-after") == b"1"
    assert held == 0


def test_a_body_that_does_not_arrive_in_time_is_a_408_and_the_app_sees_a_disconnect() -> None:
    async def scenario() -> tuple[Client, list[str]]:
        seen: list[str] = []
        middleware = limits(reading_app(seen=seen), read_timeout_s=0.05)
        trickle = Client([b"{"], stall=True)  # one byte, then nothing more
        await middleware(http_scope(content_length=100), trickle.receive, trickle.send)
        return trickle, seen

    trickle, seen = asyncio.run(scenario())
    assert trickle.status == 408
    assert (trickle.problem["field"], trickle.problem["limit"]) == ("body", 0.05)
    assert trickle.header(b"connection") == b"close"
    assert seen == ["http.request", "http.disconnect"]
    assert len(trickle.sent) == 2  # the refusal only: what the app said after was dropped


def test_the_deadline_is_for_the_whole_body_not_each_chunk() -> None:
    """A byte every 30 ms beats any per-chunk timeout of 50 ms; the whole-body one ends it."""

    async def scenario() -> Client:
        middleware = limits(reading_app(), read_timeout_s=0.2)
        trickle = Client([])

        async def drip() -> None:
            for _ in range(100):
                await asyncio.sleep(0.03)
                trickle.queue.put_nowait({"type": "http.request", "body": b" ", "more_body": True})

        dripping = asyncio.create_task(drip())
        await middleware(http_scope(content_length=100), trickle.receive, trickle.send)
        dripping.cancel()
        return trickle

    assert asyncio.run(scenario()).status == 408


def test_a_streamed_upload_is_timed_per_chunk_and_exempt_from_the_size_bounds() -> None:
    async def scenario() -> tuple[Client, Client]:
        middleware = limits(reading_app(), read_timeout_s=0.05)
        large = Client([b"x" * 5_000] * 4)  # over max_bytes and the in-flight budget
        await middleware(http_scope("/v1/batches", 20_000), large.receive, large.send)
        stalled = Client([b"x"], stall=True)
        await middleware(http_scope("/v1/batches"), stalled.receive, stalled.send)
        return large, stalled

    large, stalled = asyncio.run(scenario())
    assert (large.status, stalled.status) == (200, 408)


def test_a_body_over_the_size_limit_is_a_413_by_length_or_while_streaming() -> None:
    async def scenario() -> tuple[Client, Client, list[str]]:
        seen: list[str] = []
        middleware = limits(reading_app(seen=seen), in_flight_bytes=100_000)
        announced = Client([b"x"])
        await middleware(http_scope(content_length=10_001), announced.receive, announced.send)
        streamed = Client([b"x" * 6_000, b"x" * 6_000])
        await middleware(http_scope(), streamed.receive, streamed.send)
        return announced, streamed, seen

    announced, streamed, seen = asyncio.run(scenario())
    assert (announced.status, streamed.status) == (413, 413)
    assert seen == ["http.request", "http.disconnect"]  # the announced one was never read
    assert streamed.problem["limit"] == 10_000
