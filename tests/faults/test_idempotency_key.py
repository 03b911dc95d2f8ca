"""Must-show 8: ``Idempotency-Key`` on POST /v1/comparisons and /v1/recordings.

Two identical requests with one key sent at the same moment create one
comparison; the key with a different body is refused (422); a retry after
the first finished gets its answer again; another tenant's key of the same
name is its own.
"""

from __future__ import annotations

import threading
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e.client import assert_problem, upload, wait_for
from tests.e2e.stack import Stack
from tests.faults.conftest import SAMPLE, client_of, sql, upload_pair

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def api(stack: Stack) -> Iterator[httpx.Client]:
    with client_of(stack) as client:
        yield client


@pytest.fixture(scope="module")
def pair(api: httpx.Client, corpus: Path) -> tuple[str, str]:
    return upload_pair(api, corpus)


def _body(pair: tuple[str, str]) -> dict[str, Any]:
    return {"reference_id": pair[0], "candidate_id": pair[1]}


def _comparisons(stack: Stack) -> int:
    return int(sql(stack, "SELECT count(*) FROM comparisons")[0][0])  # type: ignore[call-overload]


def test_two_identical_posts_at_the_same_moment_with_one_key_create_one_comparison(
    stack: Stack, pair: tuple[str, str]
) -> None:
    key = str(uuid.uuid4())
    before = _comparisons(stack)
    clients = [client_of(stack) for _ in range(2)]
    barrier = threading.Barrier(len(clients))
    answers: list[httpx.Response] = []

    def post(client: httpx.Client) -> None:
        barrier.wait()
        answers.append(
            client.post("/v1/comparisons", json=_body(pair), headers={"Idempotency-Key": key})
        )

    threads = [threading.Thread(target=post, args=(client,)) for client in clients]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(30)
    for client in clients:
        client.close()

    assert _comparisons(stack) == before + 1
    statuses = sorted(answer.status_code for answer in answers)
    assert statuses in ([202, 202], [202, 409]), [a.text for a in answers]
    created = [answer.json()["id"] for answer in answers if answer.status_code == 202]
    assert len(set(created)) == 1
    for answer in answers:
        if answer.status_code == 409:
            assert_problem(answer, 409, "idempotency_key_in_use")


def test_a_retry_after_the_first_finished_replays_its_answer(
    stack: Stack, api: httpx.Client, pair: tuple[str, str]
) -> None:
    headers = {"Idempotency-Key": str(uuid.uuid4())}
    first = api.post("/v1/comparisons", json=_body(pair), headers=headers)
    assert first.status_code == 202, first.text
    assert wait_for(api, first.json()["id"])["status"] == "succeeded"
    before = _comparisons(stack)

    again = api.post("/v1/comparisons", json=_body(pair), headers=headers)
    assert again.status_code == 202
    assert again.json() == first.json()
    assert again.headers["location"] == first.headers["location"]
    assert again.headers["idempotent-replayed"] == "true"
    assert _comparisons(stack) == before


def test_the_same_key_with_a_different_body_answers_422(
    stack: Stack, api: httpx.Client, pair: tuple[str, str]
) -> None:
    headers = {"Idempotency-Key": str(uuid.uuid4())}
    assert api.post("/v1/comparisons", json=_body(pair), headers=headers).status_code == 202
    before = _comparisons(stack)
    swapped = {"reference_id": pair[1], "candidate_id": pair[0]}
    answer = api.post("/v1/comparisons", json=swapped, headers=headers)
    assert_problem(answer, 422, "idempotency_key_reused")
    assert _comparisons(stack) == before


def test_an_error_answer_frees_the_key_for_a_retry(
    stack: Stack, api: httpx.Client, pair: tuple[str, str]
) -> None:
    headers = {"Idempotency-Key": str(uuid.uuid4())}
    missing = {"reference_id": str(uuid.uuid4()), "candidate_id": pair[1]}
    assert_problem(api.post("/v1/comparisons", json=missing, headers=headers), 404)
    assert api.post("/v1/comparisons", json=_body(pair), headers=headers).status_code == 202


def test_another_tenants_key_of_the_same_name_does_not_collide(
    stack: Stack, api: httpx.Client, pair: tuple[str, str], corpus: Path
) -> None:
    headers = {"Idempotency-Key": "shared-name"}
    mine = api.post("/v1/comparisons", json=_body(pair), headers=headers)
    assert mine.status_code == 202, mine.text
    with client_of(stack, "idempotency-other-lab") as other:
        their_pair = upload_pair(other, corpus)
        theirs = other.post("/v1/comparisons", json=_body(their_pair), headers=headers)
    assert theirs.status_code == 202, theirs.text
    assert theirs.json()["id"] != mine.json()["id"]
    assert "idempotent-replayed" not in theirs.headers


def test_an_upload_retried_with_its_key_replays_the_first_answer(
    api: httpx.Client, corpus: Path
) -> None:
    path = corpus / SAMPLE / "Eb015pr.c3d"
    headers = {"Idempotency-Key": str(uuid.uuid4())}
    with open(path, "rb") as file:
        first = api.post(
            "/v1/recordings", files={"file": (path.name, file)}, data={"subject": "s1"},
            headers=headers,
        )  # fmt: skip
    assert first.status_code in (200, 201), first.text
    with open(path, "rb") as file:
        again = api.post(
            "/v1/recordings", files={"file": (path.name, file)}, data={"subject": "s1"},
            headers=headers,
        )  # fmt: skip
    assert (again.status_code, again.json()) == (first.status_code, first.json())
    assert again.headers["idempotent-replayed"] == "true"
    with open(path, "rb") as file:
        other = api.post(
            "/v1/recordings", files={"file": (path.name, file)}, data={"subject": "s2"},
            headers=headers,
        )  # fmt: skip
    assert_problem(other, 422, "idempotency_key_reused")
    assert upload(api, path).json()["id"] == first.json()["id"]
