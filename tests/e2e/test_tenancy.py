"""Tenancy: each key sees its own tenant's data only; keys are checked on every request.

Tenant A is the default tenant (``api``), tenant B another one
(``other_tenant_api``). Whatever B has, A is answered 404, as if it did not
exist: reading, listing, downloading, comparing, deleting.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest

from api.auth import KEY_CACHE_S
from services.keys import hash_key
from tests.conftest import REPO
from tests.e2e.client import (
    all_recordings,
    assert_problem,
    bearer,
    compare_ids,
    keyed_client,
    make_key,
    upload,
)
from tests.e2e.db import rows_containing, text_columns
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def b_recording(other_tenant_api: httpx.Client, corpus: Path) -> dict[str, Any]:
    """A recording only tenant B has (a file nobody else uploads)."""
    path = corpus / "kineticstoolkit/data/c3d_test_suite/Sample02/pc_int.c3d"
    response = upload(other_tenant_api, path, data={"subject": "b-subject"})
    assert response.status_code in (200, 201), response.text
    body: dict[str, Any] = response.json()
    return body


def test_another_tenants_recording_answers_404_to_get_download_and_delete(
    api: httpx.Client, b_recording: dict[str, Any], other_tenant_api: httpx.Client
) -> None:
    theirs = b_recording["id"]
    assert_problem(api.get(f"/v1/recordings/{theirs}"), 404, "recording_not_found")
    assert_problem(api.get(f"/v1/recordings/{theirs}/file"), 404, "recording_not_found")
    assert_problem(api.delete(f"/v1/recordings/{theirs}"), 404, "recording_not_found")
    # Still there for its owner.
    assert other_tenant_api.get(f"/v1/recordings/{theirs}").status_code == 200
    assert other_tenant_api.get(f"/v1/recordings/{theirs}/file").status_code == 200


def test_another_tenants_recordings_are_not_listed_or_found_by_sha256(
    api: httpx.Client, b_recording: dict[str, Any], other_tenant_api: httpx.Client
) -> None:
    assert b_recording["id"] not in {item["id"] for item in all_recordings(api)}
    by_hash = api.get("/v1/recordings", params={"sha256": b_recording["sha256"]})
    assert by_hash.status_code == 200 and by_hash.json()["items"] == []
    by_subject = api.get("/v1/recordings", params={"subject": "b-subject"})
    assert by_subject.json()["items"] == []
    mine = {item["id"] for item in all_recordings(other_tenant_api)}
    assert b_recording["id"] in mine


def test_another_tenants_recording_cannot_be_compared(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], b_recording: dict[str, Any]
) -> None:
    mine, theirs = recordings["reference"]["id"], b_recording["id"]
    for pair in ((mine, theirs), (theirs, mine), (theirs, theirs)):
        ids = {"reference_id": pair[0], "candidate_id": pair[1]}
        response = api.post("/v1/comparisons", json=ids)
        body = assert_problem(response, 404, "recording_not_found")
        assert theirs in body["detail"]


def test_another_tenants_comparisons_are_not_readable_or_listed(
    api: httpx.Client,
    other_tenant_api: httpx.Client,
    recordings: dict[str, dict[str, Any]],
    b_recording: dict[str, Any],
) -> None:
    a_done = compare_ids(api, recordings["reference"]["id"], recordings["candidate"]["id"])
    b_done = compare_ids(other_tenant_api, b_recording["id"], b_recording["id"])
    assert a_done["status"] == b_done["status"] == "succeeded"
    assert_problem(other_tenant_api.get(f"/v1/comparisons/{a_done['id']}"), 404)
    assert_problem(api.get(f"/v1/comparisons/{b_done['id']}"), 404, "comparison_not_found")
    a_listed = {c["id"] for c in api.get("/v1/comparisons", params={"limit": 500}).json()["items"]}
    assert a_done["id"] in a_listed and b_done["id"] not in a_listed
    filtered = api.get("/v1/comparisons", params={"recording_id": b_recording["id"]})
    assert filtered.json()["items"] == []


def test_the_same_file_gives_each_tenant_its_own_recording(
    api: httpx.Client,
    other_tenant_api: httpx.Client,
    recordings: dict[str, dict[str, Any]],
    reference_file: Path,
) -> None:
    theirs = upload(other_tenant_api, reference_file)
    assert theirs.status_code in (200, 201), theirs.text
    assert theirs.json()["id"] != recordings["reference"]["id"]
    # The uploader's metadata is per tenant too.
    assert theirs.json()["subject"] is None
    assert api.get(f"/v1/recordings/{theirs.json()['id']}").status_code == 404


def test_no_key_answers_401_with_a_bearer_challenge(anonymous_api: httpx.Client) -> None:
    nobody = uuid.uuid4()
    for method, path in (
        ("GET", "/v1/recordings"),
        ("POST", "/v1/recordings"),
        ("GET", f"/v1/recordings/{nobody}"),
        ("GET", f"/v1/recordings/{nobody}/file"),
        ("DELETE", f"/v1/recordings/{nobody}"),
        ("GET", "/v1/comparisons"),
        ("POST", "/v1/comparisons"),
        ("GET", f"/v1/comparisons/{nobody}"),
        ("POST", "/v1/erasures"),
    ):
        response = anonymous_api.request(method, path)
        assert_problem(response, 401, "missing_api_key")
        assert response.headers["www-authenticate"].startswith("Bearer"), (method, path)


@pytest.mark.parametrize(
    "authorization",
    [
        "Bearer c3d_" + "A" * 43,  # well formed, never issued
        "Bearer not-a-key",
        "Bearer c3d_",
        "Basic dXNlcjpwYXNz",
        "c3d_" + "A" * 43,  # no scheme
    ],
)
def test_a_key_that_is_not_one_answers_401(anonymous_api: httpx.Client, authorization: str) -> None:
    response = anonymous_api.get("/v1/recordings", headers={"Authorization": authorization})
    body = assert_problem(response, 401)
    expected = "invalid_api_key" if authorization.startswith("Bearer ") else "bearer_scheme_missing"
    assert body["code"] == expected
    assert response.headers["www-authenticate"].startswith("Bearer")


def test_health_and_docs_need_no_key(anonymous_api: httpx.Client) -> None:
    for path in ("/healthz", "/readyz", "/docs", "/openapi.json"):
        assert anonymous_api.get(path).status_code == 200, path


def test_openapi_declares_the_bearer_scheme(anonymous_api: httpx.Client) -> None:
    schema = anonymous_api.get("/openapi.json").json()
    schemes = schema["components"]["securitySchemes"]
    assert any(s == {"type": "http", "scheme": "bearer", **s} for s in schemes.values())


def refused_soon(client: httpx.Client, headers: dict[str, str]) -> httpx.Response:
    """The first 401 for a revoked key: the API remembers a valid key for KEY_CACHE_S."""
    deadline = time.monotonic() + KEY_CACHE_S + 1.0
    while True:
        response = client.get("/v1/recordings", headers=headers)
        if response.status_code != 200 or time.monotonic() > deadline:
            return response
        time.sleep(0.1)


def _cli(stack: Stack, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cli", "keys", *args],
        cwd=REPO,
        env={**os.environ, "DATABASE_URL": stack.database_url},
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_keys_made_and_revoked_with_the_cli_work_until_revoked(stack: Stack) -> None:
    made = _cli(stack, "create", "--tenant", "lab-cli", "--name", "ci")
    assert made.returncode == 0, made.stderr
    key = made.stdout.strip()
    assert key.startswith("c3d_") and len(key) >= 4 + 43
    with keyed_client(stack.url, key) as client:
        assert client.get("/v1/recordings").json()["items"] == []  # a new, empty tenant

        listed = _cli(stack, "list", "--tenant", "lab-cli")
        assert listed.returncode == 0, listed.stderr
        assert key not in listed.stdout and key[:12] in listed.stdout
        assert "active" in listed.stdout

        revoked = _cli(stack, "revoke", key[:12])
        assert revoked.returncode == 0, revoked.stderr
        body = assert_problem(refused_soon(client, {}), 401, "invalid_api_key")
        assert "revoked" in body["detail"]
    assert "revoked" in _cli(stack, "list", "--tenant", "lab-cli").stdout
    unknown = _cli(stack, "revoke", "c3d_nothere")
    assert unknown.returncode == 1 and "no API key" in unknown.stderr


def test_a_revoked_key_answers_401_and_the_others_still_work(
    stack: Stack, api: httpx.Client
) -> None:
    key = make_key(stack.database_url, name="to revoke")
    assert api.get("/v1/recordings", headers=bearer(key)).status_code == 200
    done = _cli(stack, "revoke", key[:12])
    assert done.returncode == 0, done.stderr
    assert_problem(refused_soon(api, bearer(key)), 401, "invalid_api_key")
    assert api.get("/v1/recordings").status_code == 200  # the fixture's key


def test_the_database_holds_no_plaintext_key(
    stack: Stack,
    api: httpx.Client,
    api_key: str,
    other_tenant_key: str,
    b_recording: dict[str, Any],
) -> None:
    columns = text_columns(stack.database_url)
    assert ("api_keys", "key_hash") in columns and len(columns) > 10
    for key in (api_key, other_tenant_key):
        assert api.get("/v1/recordings", headers=bearer(key)).status_code == 200
        secret = key.removeprefix("c3d_")
        assert rows_containing(stack.database_url, secret) == []
        assert rows_containing(stack.database_url, secret[8:40]) == []  # nor a part of it
        # What is stored is the hash (and the short prefix).
        stored = rows_containing(stack.database_url, hash_key(key))
        assert [(table, column) for table, column, _ in stored] == [("api_keys", "key_hash")]
