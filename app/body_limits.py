"""Bounds on request bodies, held as the app reads them: size, bytes in flight, time.

An ASGI middleware around the whole app. It wraps `receive`, which the app calls only once it
reads the body, and every route reads its body after its key was checked (`api.auth`): so a
request without a known key is answered 401 having received none of its body, and the bounds
below cost an unauthenticated client nothing it could use.

- **Size**: a body over `max_bytes` is a 413, by its Content-Length before anything is read or
  while it streams.
- **Bytes in flight**: the bodies a process holds at once (read or being read, until their
  request ends) are at most `in_flight_bytes` in all. A body announced by Content-Length
  reserves its length when the app starts reading it; a chunked one reserves as its chunks
  arrive. A body that would go over is a 503 with `Retry-After`: it is the service's load, not
  the request, that is too large. So 40 clients sending 64 MB each hold at most that budget.
- **Time**: a body must arrive in full within `read_timeout_s` of the app's first read (a 408),
  so that a body trickled a byte at a time cannot hold its memory and its connection for ever.

The streamed route (`/v1/batches`, which writes its body to disk a chunk at a time under limits
of its own) is held to the time bound per chunk instead: each chunk within `read_timeout_s`.

Each refusal is the `limit-exceeded` problem with `field` "body" and the `limit` in force; the
app is then told that the client went away (`http.disconnect`), and whatever it answers after
is dropped.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

import orjson
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.errors import PROBLEM_BASE, PROBLEM_MEDIA_TYPE


@dataclass
class _InFlight:
    """The bytes of the bodies this process holds (one event loop: no lock needed)."""

    budget: int
    held: int = field(default=0)

    def reserve(self, n: int) -> bool:
        if self.held + n > self.budget:
            return False
        self.held += n
        return True

    def release(self, n: int) -> None:
        self.held -= n


@dataclass(frozen=True)
class _Refusal:
    status: int
    title: str
    detail: str
    limit: int | float
    retry_after_s: int | None = None


class BodyLimits:
    """Refuse bodies over the size, in-flight and time bounds (see the module's docstring)."""

    def __init__(
        self,
        app: ASGIApp,
        *,
        max_bytes: int,
        in_flight_bytes: int,
        read_timeout_s: float,
        streamed_path: str,
    ) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self._limit_digits = str(max_bytes).encode()
        self.in_flight = _InFlight(in_flight_bytes)
        self.read_timeout_s = read_timeout_s
        self.streamed_path = streamed_path

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if scope["path"] == self.streamed_path:
            await self._streamed(scope, receive, send)
            return
        announced = self._content_length(scope)
        if announced is not None and announced > self.max_bytes:
            await _refuse(send, self._too_large())
            return
        loop = asyncio.get_running_loop()
        deadline: float | None = None
        seen = reserved = 0
        refused = False

        async def limited() -> Message:
            nonlocal deadline, seen, reserved
            if refused:
                return {"type": "http.disconnect"}
            if deadline is None:  # the app's first read: the body's bounds start now
                deadline = loop.time() + self.read_timeout_s
                if announced and not self.in_flight.reserve(announced):
                    return await refuse(self._busy())
                reserved = announced or 0
            try:
                async with asyncio.timeout_at(deadline):
                    message = await receive()
            except TimeoutError:
                return await refuse(self._too_slow())
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    return await refuse(self._too_large())
                if seen > reserved:  # chunked (a body longer than announced, the server ends)
                    if not self.in_flight.reserve(seen - reserved):
                        return await refuse(self._busy())
                    reserved = seen
            return message

        async def refuse(refusal: _Refusal) -> Message:
            nonlocal refused
            refused = True
            await _refuse(send, refusal)
            return {"type": "http.disconnect"}

        async def guarded_send(message: Message) -> None:
            if not refused:  # after a refusal the app has nothing more to say
                await send(message)

        try:
            await self.app(scope, limited, guarded_send)
        finally:
            self.in_flight.release(reserved)

    async def _streamed(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The streamed route: each chunk must arrive within the read timeout."""
        refused = False

        async def timed() -> Message:
            nonlocal refused
            if refused:
                return {"type": "http.disconnect"}
            try:
                async with asyncio.timeout(self.read_timeout_s):
                    return await receive()
            except TimeoutError:
                refused = True
                await _refuse(send, self._too_slow())
                return {"type": "http.disconnect"}

        async def guarded_send(message: Message) -> None:
            if not refused:
                await send(message)

        await self.app(scope, timed, guarded_send)

    def _content_length(self, scope: Scope) -> int | None:
        """The announced length, or None. One that is not a decimal number (which the HTTP
        server refuses before the app sees it) announces nothing: the bounds then hold while
        streaming. An absurdly long one is compared by its digits' count first, so that it
        costs no int() (which refuses more than 4,300 digits)."""
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                if not value.isdigit():  # bytes.isdigit: ASCII digits only
                    return None
                digits = value.lstrip(b"0") or b"0"
                if len(digits) > len(self._limit_digits):
                    return self.max_bytes + 1
                return int(digits)
        return None

    def _too_large(self) -> _Refusal:
        return _Refusal(
            413,
            "Request body too large",
            f"the body exceeds {self.max_bytes} bytes",
            self.max_bytes,
        )

    def _busy(self) -> _Refusal:
        budget = self.in_flight.budget
        return _Refusal(
            503,
            "Too many request bodies in flight",
            f"this process holds other bodies up to its limit of {budget} bytes; retry shortly",
            budget,
            retry_after_s=1,
        )

    def _too_slow(self) -> _Refusal:
        return _Refusal(
            408,
            "Request body too slow",
            f"the body did not arrive within {self.read_timeout_s:g} s",
            self.read_timeout_s,
        )


async def _refuse(send: Send, refusal: _Refusal) -> None:
    """Send the refusal as a `limit-exceeded` problem and close the connection."""
    body = orjson.dumps(
        {
            "type": PROBLEM_BASE + "limit-exceeded",
            "title": refusal.title,
            "status": refusal.status,
            "detail": refusal.detail,
            "instance": "",
            "errors": [],
            "field": "body",
            "limit": refusal.limit,
        }
    )
    headers = [
        (b"content-type", PROBLEM_MEDIA_TYPE.encode()),
        (b"content-length", str(len(body)).encode()),
        # The rest of the body is not read: the connection cannot carry another request.
        (b"connection", b"close"),
    ]
    if refusal.retry_after_s is not None:
        headers.append((b"retry-after", str(refusal.retry_after_s).encode()))
    await send({"type": "http.response.start", "status": refusal.status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
