"""A body its route cannot read is the same 422 on every route (issue 9, defect 2).

Found: a JSON body that was not UTF-8 was FastAPI's 400 "There was an error parsing the body"
on the solve and state-counts routes, and a multipart upload with too many fields or files
(or none that parses) was Starlette's 400; neither was in the OpenAPI document. Not-JSON was
a 422 `invalid-input` on trips and a 422 `validation-error` elsewhere, a trip under
`Content-Type: text/plain` was read as JSON while a quote was refused, and a body that was
not JSON on the solve and state-counts routes was a 422 before the missing key's 401.
"""

from __future__ import annotations

import json
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import BaseModel

from app.errors import PROBLEM_BASE, install_handlers
from tests.app.conftest import TenantKey
from tests.app.trips import simulated_trips

UNREADABLE = PROBLEM_BASE + "validation-error"

#: Each JSON route with a body it takes (under application/json).
ROUTES: dict[str, tuple[str, dict[str, Any]]] = {
    "solve": ("/v1/model/solve", {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}),
    "trips": ("/v1/vehicles/body-car/trips", simulated_trips(1, seed=3)[0]),
    "state-counts": (
        "/v1/vehicles/body-car/state-counts",
        {"transitions": [{"from": 0, "to": 0, "count": 5}]},
    ),
    "quotes": (
        "/v1/quotes",
        {
            "vehicle_id": "body-car",
            "currency": "EUR",
            "exposure": {"trips_per_year": 10},
            "severity": {"mean": 1000},
        },
    ),
}


def _assert_unreadable(response: Any) -> None:
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == "application/problem+json"
    problem = response.json()
    assert problem["type"] == UNREADABLE, problem
    assert [issue["field"] for issue in problem["errors"]] == ["body"], problem


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize(
    ("content", "media"),
    [
        (b"{not json", "application/json"),
        (b"", "application/json"),
        (b"\xff\xfe{}", "application/json"),  # not UTF-8
        (b'{"alpha": "\xff"}', "application/json"),  # not UTF-8 inside a string: was a 400
        (None, "text/plain"),  # JSON, said to be something else
        (None, "multipart/form-data; boundary=x"),
        (None, "application/x-www-form-urlencoded"),
    ],
)
def test_a_body_that_is_not_json_is_the_same_422_on_every_route(
    client: TestClient, tenant: TenantKey, route: str, content: bytes | None, media: str
) -> None:
    path, body = ROUTES[route]
    response = client.post(
        path,
        content=json.dumps(body).encode() if content is None else content,
        headers={**tenant.headers, "Content-Type": media},
    )
    _assert_unreadable(response)
    assert client.get("/v1/vehicles/body-car/profile", headers=tenant.headers).status_code == 404


@pytest.mark.parametrize("route", ["solve", "state-counts", "trips"])
@pytest.mark.parametrize("media", [None, "application/json; charset=utf-8", "application/x+json"])
def test_json_is_read_when_the_content_type_says_so_or_says_nothing(
    client: TestClient, tenant: TenantKey, route: str, media: str | None
) -> None:
    path, body = ROUTES[route]
    headers = {**tenant.headers, **({"Content-Type": media} if media else {})}
    response = client.post(path, content=json.dumps(body).encode(), headers=headers)
    assert response.status_code in (200, 201), response.text


@pytest.mark.parametrize("route", ROUTES)
@pytest.mark.parametrize("content", [b"{not json", b"\xff", b"{}"])
def test_a_body_without_a_key_is_a_401_whatever_it_holds(
    client: TestClient, route: str, content: bytes
) -> None:
    path, _ = ROUTES[route]
    response = client.post(path, content=content, headers={"Content-Type": "application/json"})
    assert response.status_code == 401, response.text


CSV = b"vehicle_id,trip_id,t_s,ttc_s\nbody-car,t1,0.0,2.1\n"


@pytest.mark.parametrize(
    "request_kwargs",
    [
        # More fields than the route takes (4): python-multipart's max_fields.
        {"files": {**{f"field{i}": (None, "x") for i in range(2000)}, "file": ("log.csv", CSV)}},
        # More files than it takes (1): max_files.
        {"files": [("file", ("a.csv", CSV, "text/csv")), ("file", ("b.csv", CSV, "text/csv"))]},
        {"content": b"--x\r\nnot a part", "headers": {"Content-Type": "multipart/form-data"}},
        {"content": b"garbage", "headers": {"Content-Type": "multipart/form-data; boundary=x"}},
    ],
    ids=["2000-fields", "2-files", "no-boundary", "no-parts"],
)
def test_a_multipart_upload_the_parser_refuses_is_the_same_422(
    client: TestClient, tenant: TenantKey, request_kwargs: dict[str, Any]
) -> None:
    kwargs = dict(request_kwargs)  # the parameter is shared by both databases' runs
    headers = {**tenant.headers, **kwargs.pop("headers", {})}
    response = client.post("/v1/batches", headers=headers, **kwargs)
    _assert_unreadable(response)


class _Body(BaseModel):
    name: str


def test_a_declared_body_that_fastapi_cannot_parse_is_the_same_422() -> None:
    """The mapping lives in app.errors: a route that declares its body gets it too."""
    app = FastAPI()
    install_handlers(app)

    @app.post("/declared")
    async def declared(body: _Body) -> dict[str, str]:
        return {"name": body.name}

    with TestClient(app) as declared_client:
        sent = declared_client.post(
            "/declared", content=b'{"name": "\xff"}', headers={"Content-Type": "application/json"}
        )
    _assert_unreadable(sent)
    assert "There was an error parsing the body" in sent.json()["errors"][0]["detail"]
