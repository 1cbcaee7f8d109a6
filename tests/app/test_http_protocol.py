"""Requests offering a cleartext HTTP/2 upgrade are served as plain HTTP/1.1.

Java's HttpClient and Spring's RestClient send the three headers below on every request. The
service runs as deployed (`riskpricing serve`, the Dockerfile's command, here with two workers:
the requests are served by worker processes that got the protocol through uvicorn's
multiprocess start), and the requests go over a raw socket, so that the bytes on the wire are
exactly these: a trip and a quote, each with a Content-Length and chunked (the chunked bodies
sent after the head, as a client writing them later would), then pipelined.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from tests.app.conftest import ROOT, _free_port, wait_until_healthy

KEY = "h2c-test-key-0123456789abcdef0123456789"
OFFER = (
    b"Connection: Upgrade, HTTP2-Settings\r\n"
    b"Upgrade: h2c\r\n"
    b"HTTP2-Settings: AAMAAABkAAQAoAAAAAIAAAAA\r\n"
)
QUOTE = {
    "vehicle_id": "JAVA-0001",
    "currency": "EUR",
    "exposure": {"trips_per_year": 1000},
    "traffic": [{"share": 1, "density_veh_per_km": 18}],
    "severity": {"mean": 4500, "cv": 1.2},
    "pricing": {"principle": "standard_deviation", "loading": 0.1, "expense_ratio": 0.25},
}


def trip(trip_id: str) -> bytes:
    """Twelve frames of a vehicle's own TTC (README's example)."""
    return json.dumps(
        {
            "trip_id": trip_id,
            "density_veh_per_km": 22,
            "frames": {
                "t_s": [round(i / 15, 4) for i in range(12)],
                "ttc_s": [None, None, 2.3, 2.1, 2.1, 1.9, 2.1, 2.3, 2.3, None, None, None],
            },
        }
    ).encode()


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """`riskpricing serve --workers 2` on a new SQLite database; its URL."""
    workdir = tmp_path_factory.mktemp("h2c")
    port = _free_port()
    env = {key: value for key, value in os.environ.items() if not key.startswith("RISKPRICING_")}
    env |= {
        "RISKPRICING_DATABASE_URL": f"sqlite:///{workdir / 'service.db'}",
        "RISKPRICING_BATCH_DIR": str(workdir / "spool"),
        "RISKPRICING_BOOTSTRAP_API_KEY": KEY,
    }
    command = [sys.executable, "-m", "app.cli", "serve", "--port", str(port), "--workers", "2"]
    server = subprocess.Popen(command, cwd=ROOT, env=env, stderr=subprocess.DEVNULL)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_healthy(url, server)
        yield url
    finally:
        server.terminate()
        server.wait(timeout=60)


def head(path: str, framing: bytes) -> bytes:
    return (
        (
            f"POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {KEY}\r\n"
            "Content-Type: application/json\r\n"
        ).encode()
        + OFFER
        + framing
        + b"\r\n"
    )


def with_length(path: str, body: bytes) -> bytes:
    return head(path, f"Content-Length: {len(body)}\r\n".encode()) + body


def chunked(body: bytes) -> bytes:
    """The body as two chunks and the last, empty one."""
    half = len(body) // 2
    return b"".join(
        f"{len(part):x}\r\n".encode() + part + b"\r\n" for part in (body[:half], body[half:])
    ) + (b"0\r\n\r\n")


def responses(connection: socket.socket, count: int) -> list[tuple[int, dict[str, object]]]:
    """The next `count` responses on the connection: status and JSON body (the service's
    answers carry a Content-Length)."""
    buffer = b""
    answers: list[tuple[int, dict[str, object]]] = []
    while len(answers) < count:
        while b"\r\n\r\n" not in buffer:
            received = connection.recv(65536)
            assert received, f"connection closed after {len(answers)} answers: {buffer!r}"
            buffer += received
        response_head, buffer = buffer.split(b"\r\n\r\n", 1)
        lines = response_head.decode("latin-1").split("\r\n")
        fields = dict(line.lower().split(": ", 1) for line in lines[1:])
        length = int(fields["content-length"])
        while len(buffer) < length:
            received = connection.recv(65536)
            assert received, "connection closed within a body"
            buffer += received
        answers.append((int(lines[0].split()[1]), json.loads(buffer[:length])))
        buffer = buffer[length:]
    return answers


def connect(url: str) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    connection = socket.create_connection((host, int(port)), timeout=30)
    connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return connection


def test_a_trip_and_a_quote_with_a_content_length_are_served(service: str) -> None:
    path = "/v1/vehicles/JAVA-0001/trips"
    with connect(service) as connection:
        connection.sendall(with_length(path, trip("length")))
        [(status, answer)] = responses(connection, 1)
        assert status == 201, answer
        assert answer["trip"]["trip_id"] == "length"  # type: ignore[index]
        assert answer["trip"]["n_frames"] == 12  # type: ignore[index]
        # The same connection serves the next request: the parser was left in order.
        connection.sendall(with_length("/v1/quotes", json.dumps(QUOTE).encode()))
        [(status, answer)] = responses(connection, 1)
    assert status == 201, answer
    assert answer["vehicle_id"] == "JAVA-0001"


def test_a_chunked_trip_and_quote_sent_after_their_heads_are_served(service: str) -> None:
    path = "/v1/vehicles/JAVA-0002/trips"
    with connect(service) as connection:
        connection.sendall(head(path, b"Transfer-Encoding: chunked\r\n"))
        time.sleep(0.05)  # the body in a read of its own, after the head's
        connection.sendall(chunked(trip("chunked")))
        [(status, answer)] = responses(connection, 1)
        assert status == 201, answer
        assert answer["trip"]["n_frames"] == 12  # type: ignore[index]
        connection.sendall(head("/v1/quotes", b"Transfer-Encoding: chunked\r\n"))
        time.sleep(0.05)
        connection.sendall(chunked(json.dumps({**QUOTE, "vehicle_id": "JAVA-0002"}).encode()))
        [(status, answer)] = responses(connection, 1)
    assert status == 201, answer
    assert answer["vehicle_id"] == "JAVA-0002"


def test_pipelined_requests_each_offering_the_upgrade_are_all_served(service: str) -> None:
    requests = [
        with_length("/v1/vehicles/JAVA-0003/trips", trip("first")),
        head("/v1/vehicles/JAVA-0003/trips", b"Transfer-Encoding: chunked\r\n")
        + chunked(trip("second")),
        with_length("/v1/quotes", json.dumps({**QUOTE, "vehicle_id": "JAVA-0003"}).encode()),
    ]
    with connect(service) as connection:
        connection.sendall(b"".join(requests))  # one write: the server reads them together
        answers = responses(connection, len(requests))
    assert [status for status, _ in answers] == [201, 201, 201], answers
    assert [answer["trip"]["trip_id"] for _, answer in answers[:2]] == ["first", "second"]  # type: ignore[index]
