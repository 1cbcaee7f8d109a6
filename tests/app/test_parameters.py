"""Every query parameter, path segment and header of every operation, sent anything: a
documented 4xx problem naming it, never a 5xx (issue 9, defect 1).

Found: a page cursor of Unicode digits (`?cursor=¹`) was a 500, because `str.isdigit` takes
digits that `int()` refuses ('¹') or reads ('٣' is 3); a quote or job id or an
Idempotency-Key with a NUL reached PostgreSQL, which refuses NUL in text (a 500); a
Content-Length of more than 4,300 digits was a 500 (`int()` refuses to convert it); and
`/v1/quotes/` (an empty id) was a redirect to a route answering 405.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.config import Settings
from app.main import app as default_app
from tests.app.conftest import TenantKey
from tests.app.trips import simulated_trips

#: Every operation of the app's document, read at collection: a new route is covered too.
OPERATIONS = [
    (method, path, operation["operationId"])
    for path, methods in default_app.openapi()["paths"].items()
    for method, operation in methods.items()
]

#: Examples per operation: about 12 s for all operations on both databases.
EXAMPLES = 60

#: A trip log with one row, for the upload route.
CSV_LOG = (
    b"vehicle_id,trip_id,t_s,x_follow_m,v_follow_mps,x_lead_m,v_lead_mps,length_m,ttc_s\n"
    b"fuzz-car,log-1,0.0,,,,,,2.1\n"
)

#: Values the service takes for headers that have no schema to say so.
HEADER_VALUES = {
    "content-type": [
        "text/csv",
        "application/x-ndjson",
        "application/vnd.apache.parquet",
        "multipart/form-data; boundary=x",
    ],
    "content-encoding": ["gzip", "identity"],
}

#: Digits by `str.isdigit` that are not decimal ('¹', '①'): `int()` refuses them.
DIGITS_INT_REFUSES = [c for c in map(chr, range(0x110000)) if c.isdigit() and not c.isdecimal()]

#: Characters no HTTP field value carries (RFC 9110 5.5: a server rejects or replaces them).
NOT_IN_FIELDS = {"\r", "\n", "\x00"}


@dataclass(frozen=True)
class Known:
    """Ids that exist for the tenant, so that a valid path reaches the code behind it."""

    vehicle_id: str
    quote_id: str
    job_id: str


@pytest.fixture
def known(
    client: TestClient,
    tenant: TenantKey,
    settings: Settings,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> Known:
    # Uploads go to this test's directory (the settings object is the client app's).
    monkeypatch.setattr(settings, "batch_dir", str(tmp_path / "batches"))
    for body in simulated_trips(3, seed=5, p3=0.05):
        posted = client.post(
            "/v1/vehicles/fuzz-car/trips",
            json={**body, "density_veh_per_km": 20.0},
            headers=tenant.headers,
        )
        assert posted.status_code == 201, posted.text
    quoted = client.post(
        "/v1/quotes",
        json={
            "vehicle_id": "fuzz-car",
            "currency": "EUR",
            "exposure": {"trips_per_year": 500},
            "severity": {"mean": 3000, "cv": 1.0},
        },
        headers=tenant.headers,
    )
    assert quoted.status_code == 201, quoted.text
    uploaded = client.post(
        "/v1/batches", content=CSV_LOG, headers={**tenant.headers, "Content-Type": "text/csv"}
    )
    assert uploaded.status_code == 202, uploaded.text
    return Known("fuzz-car", quoted.json()["quote_id"], uploaded.json()["job_id"])


def _raw(headers: dict[str, str]) -> dict[bytes, bytes]:
    """Headers as bytes, to send what a str header cannot (UTF-8, control characters)."""
    return {name.lower().encode(): value.encode() for name, value in headers.items()}


def _schema(parameter: dict[str, Any]) -> dict[str, Any]:
    """The parameter's schema, its non-null branch where it is optional."""
    schema: dict[str, Any] = parameter.get("schema", {})
    for branch in schema.get("anyOf", []):
        if branch.get("type") != "null":
            return {**schema, **branch}
    return schema


def _valid(parameter: dict[str, Any], known: Known) -> st.SearchStrategy[str]:
    """Values the parameter takes, so that the other parameters' values get past it."""
    name = parameter["name"]
    if hasattr(known, name):
        return st.just(getattr(known, name))
    if name.lower() in HEADER_VALUES:
        return st.sampled_from(HEADER_VALUES[name.lower()])
    schema = _schema(parameter)
    if "enum" in schema:
        return st.sampled_from([str(value) for value in schema["enum"]])
    if schema.get("type") == "boolean":
        return st.sampled_from(["true", "false"])
    if schema.get("type") == "integer":
        low, high = schema.get("minimum", -(10**6)), schema.get("maximum", 10**6)
        return st.integers(int(low), int(high)).map(str)
    if "pattern" in schema:
        return st.from_regex(schema["pattern"], fullmatch=True)
    return st.text()


def _arbitrary(parameter: dict[str, Any]) -> st.SearchStrategy[str]:
    """Anything a client can send there: any text, numerals of every script, empty."""
    # Drawn digit by digit from each kind alike (as one alphabet, the rare kind is rarely met).
    numerals = st.lists(
        st.sampled_from("0123456789")
        | st.characters(categories=["Nd"])
        | st.sampled_from(DIGITS_INT_REFUSES),
        min_size=1,
        max_size=3,
    ).map("".join)
    anything = st.one_of(st.text(), numerals, st.just(""))
    if parameter["in"] == "header":
        return anything.map(lambda text: "".join(c for c in text if c not in NOT_IN_FIELDS))
    if parameter["in"] == "path":
        # A segment of dots is normalised away by clients: it names another path.
        return anything.filter(lambda text: text == "" or text.strip(".") != "")
    return anything


Values = dict[tuple[str, str], str | None]


def _requests(parameters: list[dict[str, Any]], known: Known) -> st.SearchStrategy[Values]:
    """One parameter sent anything, the others valid or (but in a path) left out: so that an
    odd value meets the code behind the other parameters' checks."""

    @st.composite
    def values(draw: st.DrawFn) -> Values:
        target = draw(st.sampled_from(parameters)) if parameters else None
        drawn: Values = {}
        for parameter in parameters:
            fuzzed = parameter is target
            options: list[st.SearchStrategy[str | None]] = [
                _arbitrary(parameter) if fuzzed else _valid(parameter, known)
            ]
            if parameter["in"] != "path":
                options.append(st.none())
            drawn[parameter["in"], parameter["name"]] = draw(st.one_of(options))
        return drawn

    return values()


def _body(operation: dict[str, Any], spec: dict[str, Any], known: Known) -> tuple[bytes, str]:
    """A body the operation takes (its schema's example), and its media type."""
    content = operation.get("requestBody", {}).get("content", {})
    if "application/json" not in content:
        return (CSV_LOG, "text/csv") if content else (b"", "")
    reference = content["application/json"].get("schema", {}).get("$ref", "")
    schema = spec["components"]["schemas"].get(reference.rsplit("/", 1)[-1], {})
    example = dict((schema.get("examples") or [{}])[0])
    if "vehicle_id" in example:
        example["vehicle_id"] = known.vehicle_id
    return json.dumps(example).encode(), "application/json"


@pytest.mark.parametrize(
    ("method", "path"), [(m, p) for m, p, _ in OPERATIONS], ids=[i for *_, i in OPERATIONS]
)
def test_any_parameter_value_is_answered_with_a_documented_status(
    client: TestClient, tenant: TenantKey, known: Known, method: str, path: str
) -> None:
    spec = client.app.openapi()  # type: ignore[attr-defined]
    operation = spec["paths"][path][method]
    documented = {int(status) for status in operation["responses"]}
    parameters = operation.get("parameters", [])
    body, media = _body(operation, spec, known)

    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
    )
    @given(_requests(parameters, known))
    def answers_as_documented(values: Values) -> None:
        url = path
        query: dict[str, str] = {}
        headers = _raw(tenant.headers)
        if media:
            headers[b"content-type"] = media.encode()
        for (where, name), value in values.items():
            if where == "path":
                assert value is not None
                url = url.replace("{" + name + "}", quote(value, safe=""))
            elif where == "query" and value is not None:
                query[name] = value
            elif where == "header" and value is not None:
                headers[name.lower().encode()] = value.encode()  # the app reads it as Latin-1
            elif where == "header":
                headers.pop(name.lower().encode(), None)
        response = client.request(
            method.upper(), url, params=query, headers=headers, content=body or None
        )
        assert response.status_code < 500, (values, response.text)
        assert response.status_code in documented, (values, response.status_code, response.text)
        if response.status_code >= 400:
            assert response.headers["content-type"] == "application/problem+json", values

    answers_as_documented()


def _fields(response: Any) -> list[str]:
    return [issue["field"] for issue in response.json()["errors"]]


@pytest.mark.parametrize("listing", ["profiles", "quotes"])
@pytest.mark.parametrize(
    "cursor",
    ["¹", "①", "٣", "0", "007", "-1", "+1", " 1", "1 ", "1\n", "1" * 19, "", "1\x00", "abc"],
)
def test_a_cursor_the_service_did_not_issue_is_a_422_naming_it(
    client: TestClient, tenant: TenantKey, known: Known, listing: str, cursor: str
) -> None:
    # '¹' and '①' pass str.isdigit and int() refuses them (a 500); int('٣') is 3 (a page).
    response = client.get(
        f"/v1/vehicles/{known.vehicle_id}/{listing}",
        params={"cursor": cursor},
        headers=tenant.headers,
    )
    assert response.status_code == 422, response.text
    assert _fields(response) == ["query.cursor"]


@pytest.mark.parametrize(
    ("path", "field"), [("/v1/quotes/{}", "path.quote_id"), ("/v1/batches/{}", "path.job_id")]
)
@pytest.mark.parametrize("value", ["nope", "q_" + "0" * 31, "b_" + "A" * 32, "\x00", "é", "x" * 41])
def test_an_id_the_service_cannot_have_issued_is_a_422_naming_it(
    client: TestClient, tenant: TenantKey, path: str, field: str, value: str
) -> None:
    # A NUL reached PostgreSQL, which refuses it in text: a 500.
    response = client.get(path.format(quote(value, safe="")), headers=tenant.headers)
    assert response.status_code == 422, response.text
    assert _fields(response) == [field]


@pytest.mark.parametrize("path", ["/v1/quotes/q_{}", "/v1/batches/b_{}"])
def test_an_unknown_id_of_the_right_shape_is_a_404(
    client: TestClient, tenant: TenantKey, path: str
) -> None:
    response = client.get(path.format("0" * 32), headers=tenant.headers)
    assert response.status_code == 404, response.text


@pytest.mark.parametrize("path", ["/v1/quotes/", "/v1/batches/", "/v1/vehicles/fuzz-car/profile/"])
def test_a_path_is_exact_an_empty_id_or_a_trailing_slash_is_a_404(
    client: TestClient, tenant: TenantKey, known: Known, path: str
) -> None:
    # Was a redirect (307) to another path: GET /v1/quotes answers 405.
    response = client.get(path, headers=tenant.headers, follow_redirects=False)
    assert response.status_code == 404, response.text
    assert response.headers["content-type"] == "application/problem+json"


@pytest.mark.parametrize("key", [b"", b"k\x00", b"k\x01", b"k\tk", "clé".encode(), b"k\x7f"])
@pytest.mark.parametrize("route", ["quotes", "trips", "state-counts", "batches"])
def test_an_idempotency_key_of_other_than_printable_ascii_is_a_422_naming_it(
    client: TestClient, tenant: TenantKey, known: Known, key: bytes, route: str
) -> None:
    # A NUL reached PostgreSQL in the key's lookup: a 500. Keys are printable ASCII, as the
    # IETF draft's sf-string; an empty one was taken as a key.
    requests = {
        "quotes": ("/v1/quotes", b'{"vehicle_id": "fuzz-car"}', "application/json"),
        "trips": ("/v1/vehicles/fuzz-car/trips", b"{}", "application/json"),
        "state-counts": ("/v1/vehicles/fuzz-car/state-counts", b"{}", "application/json"),
        "batches": ("/v1/batches", CSV_LOG, "text/csv"),
    }
    path, body, media = requests[route]
    headers = {**_raw({**tenant.headers, "Content-Type": media}), b"idempotency-key": key}
    response = client.post(path, content=body, headers=headers)
    assert response.status_code == 422, response.text
    assert "header.Idempotency-Key" in _fields(response)


SOLVE = {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}


@pytest.mark.parametrize(
    "content_length",
    [b"abc", b"-1", b"1e3", b" 12", b"12 ", b"1, 2", "٣".encode(), b"0" * 5000 + b"1"],
)
def test_a_malformed_or_zero_padded_content_length_is_not_a_refusal(
    client: TestClient, tenant: TenantKey, content_length: bytes
) -> None:
    # The HTTP server refuses a malformed Content-Length before the app; should one get here,
    # it announces nothing and the body is read (within the limit) as sent. 5,000 digits
    # were a 500 (int() refuses more than 4,300).
    body = json.dumps(SOLVE).encode()
    headers = _raw({**tenant.headers, "Content-Type": "application/json"})
    headers[b"content-length"] = content_length
    response = client.post("/v1/model/solve", content=body, headers=headers)
    assert response.status_code == 200, response.text


@pytest.mark.parametrize("content_length", [b"9" * 5000, b"0" * 5000 + b"9" * 9, b"8388609"])
def test_a_content_length_over_the_limit_is_a_413_however_long(
    client: TestClient, tenant: TenantKey, settings: Settings, content_length: bytes
) -> None:
    assert settings.max_body_bytes == 8 * 1024 * 1024  # 8388608: the last one is one more
    headers = _raw({**tenant.headers, "Content-Type": "application/json"})
    headers[b"content-length"] = content_length
    response = client.post("/v1/model/solve", content=b"{}", headers=headers)
    assert response.status_code == 413, response.text
    problem = response.json()
    assert problem["type"].endswith("/limit-exceeded")
    assert (problem["field"], problem["limit"]) == ("body", settings.max_body_bytes)
