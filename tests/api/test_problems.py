"""Every error is an RFC 9457 problem; nothing raised reaches a client as a traceback."""

from __future__ import annotations

import logging
import uuid

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy.exc import OperationalError

from api import problems
from api.middleware import RequestContextMiddleware
from services.c3d.errors import TruncatedC3D
from services.errors import FieldError, InvalidOptions, RecordingNotFound
from services.storage import UploadTooLarge

PROBLEM = "application/problem+json"


def _app() -> FastAPI:
    app = FastAPI()

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("secret internals /etc/passwd")

    @app.get("/db")
    def db() -> None:
        raise OperationalError("SELECT 1", {}, Exception("connection refused"))

    @app.get("/truncated")
    def truncated() -> None:
        raise TruncatedC3D("truncated: header declares 450 frames, data holds 217")

    @app.get("/large")
    def large() -> None:
        raise UploadTooLarge(1024)

    @app.get("/missing")
    def missing() -> None:
        raise RecordingNotFound(uuid.UUID(int=7))

    @app.get("/options")
    def options() -> None:
        raise InvalidOptions([FieldError(field="method", message="Input should be 'x'")])

    @app.get("/typed/{n}")
    def typed(n: int, limit: int = 10) -> dict[str, int]:
        return {"n": n, "limit": limit}

    problems.install(app)
    app.add_middleware(RequestContextMiddleware)
    return app


@pytest.fixture
def client() -> TestClient:
    return TestClient(_app(), raise_server_exceptions=False)


def test_an_unexpected_exception_is_a_500_without_its_traceback(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.ERROR):
        response = client.get("/boom", headers={"X-Request-ID": "abc"})
    assert response.status_code == 500
    assert response.headers["content-type"] == PROBLEM
    assert response.headers["x-request-id"] == "abc"
    body = response.json()
    assert body["code"] == "internal_error" and body["request_id"] == "abc"
    assert "secret" not in response.text and "Traceback" not in response.text
    logged = [r.exc_info[1] for r in caplog.records if r.exc_info]
    assert logged and "secret internals" in str(logged[0])


@pytest.mark.parametrize(
    ("path", "status", "code"),
    [
        ("/db", 503, "database_unavailable"),
        ("/truncated", 422, "truncated"),
        ("/large", 413, "upload_too_large"),
        ("/missing", 404, "recording_not_found"),
        ("/nowhere", 404, "not_found"),
    ],
)
def test_errors_map_to_their_status_and_code(
    client: TestClient, path: str, status: int, code: str
) -> None:
    response = client.get(path)
    assert response.status_code == status
    assert response.headers["content-type"] == PROBLEM
    body = response.json()
    assert body["status"] == status and body["code"] == code
    assert body["instance"] == path
    assert body["type"].endswith(code)


def test_a_c3d_error_answers_with_the_readers_reason(client: TestClient) -> None:
    assert client.get("/truncated").json()["detail"] == (
        "truncated: header declares 450 frames, data holds 217"
    )


def test_invalid_options_name_the_field(client: TestClient) -> None:
    body = client.get("/options").json()
    assert body["errors"] == [
        {"field": "options.method", "in": "body", "message": "Input should be 'x'"}
    ]


def test_request_validation_names_the_field(client: TestClient) -> None:
    response = client.get("/typed/3", params={"limit": "many"})
    assert response.status_code == 422
    assert response.headers["content-type"] == PROBLEM
    assert [e["field"] for e in response.json()["errors"]] == ["limit"]
    assert client.get("/typed/x").json()["errors"][0] == {
        "field": "n",
        "in": "path",
        "message": "Input should be a valid integer, unable to parse string as an integer",
    }


def test_a_method_not_allowed_is_a_problem_too(client: TestClient) -> None:
    response = client.post("/boom")
    assert response.status_code == 405
    assert response.headers["content-type"] == PROBLEM
