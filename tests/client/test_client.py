"""``client.C3DSimClient`` against the real stack, and against staged failures."""

from __future__ import annotations

import hashlib
import socket
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

from client import (
    ApiError,
    C3DSimClient,
    Comparison,
    ComparisonNotFinished,
    TransportError,
    WaitTimeout,
)
from tests.client.conftest import CANDIDATE, FAST_BACKOFF, REFERENCE
from tests.client.scripted import Answer, Scripted, problem, scripted_server

EMPTY_PAGE = Answer.json(200, {"items": [], "next_cursor": None})
SHA = "ab" * 32


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@contextmanager
def staged(*answers: Answer, **options: Any) -> Iterator[tuple[Scripted, C3DSimClient]]:
    """A scripted server and a client of it (quick retries unless told otherwise)."""
    with (
        scripted_server(*answers) as server,
        C3DSimClient(server.url, "k", **{"backoff": FAST_BACKOFF, **options}) as fake,
    ):
        yield server, fake


def _comparison(status: str) -> dict[str, Any]:
    return {
        "id": str(uuid.UUID(int=7)), "status": status, "reference_id": None,
        "candidate_id": None, "created_at": "2026-12-13T00:00:00Z",
    }  # fmt: skip


def test_upload_find_compare_wait_and_read_the_result(client: C3DSimClient, tmp_path: Path) -> None:
    reference = client.upload_recording(
        REFERENCE,
        {"subject": "anna", "session": "s1", "trial": "walk01", "tags": ["gait", "2026"],
         "operator": "jk"},
    )  # fmt: skip
    candidate = client.upload(CANDIDATE, {"subject": "anna", "tags": "gait"})
    assert candidate.created and not candidate.replayed
    assert (reference.subject, reference.session, reference.trial) == ("anna", "s1", "walk01")
    assert reference.tags == ["gait", "2026"]
    assert reference.metadata == {"operator": "jk"}  # a key the form lacks: free metadata
    assert reference.sha256 == sha256(REFERENCE) and reference.frames > 0 and reference.markers

    found = client.find_recording_by_sha256(sha256(CANDIDATE).upper())
    assert found is not None and found.id == candidate.recording.id
    assert client.find_recording_by_sha256(SHA) is None
    assert client.get_recording(reference.id) == reference
    copy = client.download_recording(reference.id, tmp_path / "copy.c3d")
    assert copy.read_bytes() == REFERENCE.read_bytes()
    # page_size 1: two pages followed through their cursor.
    listed = list(client.list_recordings(subject="anna", page_size=1))
    assert {r.id for r in listed} == {reference.id, candidate.recording.id}
    assert [r.id for r in client.list_recordings(tag="2026")] == [reference.id]

    comparison = client.create_comparison(reference.id, candidate.recording.id)
    assert comparison.status in ("queued", "running", "succeeded")
    seen: list[Comparison] = []
    done = client.wait_for_comparison(comparison.id, timeout_s=120, on_progress=seen.append)
    assert done.status == "succeeded", done.error
    assert seen and seen[-1] == done
    result = client.get_result(comparison.id)
    assert done.indicators is not None and result.indicators.pearson == done.indicators.pearson
    assert result.markers_compared == len(result.per_marker) > 0
    assert {m.label for m in result.per_marker} <= set(reference.markers)
    assert len(result.per_marker[0].per_axis.pearson) == 3  # [x, y, z]
    assert result.schema_version == 2 and result.algorithm_version == done.algorithm_version
    assert [c.id for c in client.list_comparisons(recording_id=reference.id)] == [comparison.id]


def test_an_upload_retried_with_its_key_answers_as_the_first(client: C3DSimClient) -> None:
    key = f"upload-{uuid.uuid4()}"
    first = client.upload(REFERENCE, {"subject": "replay"}, idempotency_key=key)
    again = client.upload(REFERENCE, {"subject": "replay"}, idempotency_key=key)
    assert again.replayed and again.recording == first.recording
    assert again.created == first.created


def test_a_file_that_is_not_c3d_raises_the_problem(client: C3DSimClient, tmp_path: Path) -> None:
    notes = tmp_path / "notes.c3d"
    notes.write_text("these are my notes, not a motion capture\n")
    with pytest.raises(ApiError) as raised:
        client.upload_recording(notes, {"subject": "anna"})
    error = raised.value
    assert (error.status, error.code) == (422, "not_c3d")
    assert error.type == "tag:c3dsim,2026:problems/not_c3d"
    assert "not a C3D file" in error.detail and error.title
    assert error.instance == "/v1/recordings" and error.request_id
    assert not error.transient
    assert client.find_recording_by_sha256(sha256(notes)) is None


def test_a_validation_problem_carries_the_fields_at_fault(client: C3DSimClient) -> None:
    with pytest.raises(ApiError) as raised:
        client.upload_recording(REFERENCE, {"subject": "x" * 300})
    assert raised.value.status == 422 and raised.value.code == "validation_error"
    assert [e["field"] for e in raised.value.errors] == ["subject"]


def test_unknown_ids_and_an_unfinished_result(client: C3DSimClient, tmp_path: Path) -> None:
    with pytest.raises(ApiError) as raised:
        client.get_recording(uuid.uuid4())
    assert raised.value.status == 404
    with pytest.raises(ApiError) as raised:
        client.download_recording(uuid.uuid4(), tmp_path / "nothing.c3d")
    assert raised.value.status == 404 and raised.value.detail
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ApiError) as raised:
        client.create_comparison(uuid.uuid4(), uuid.uuid4())
    assert raised.value.status == 404
    running = Answer.json(200, _comparison("running"))
    with staged(running) as (_, fake), pytest.raises(ComparisonNotFinished):
        fake.get_result(uuid.UUID(int=7))


def test_503_twice_then_an_answer() -> None:
    retries: list[tuple[int, float, str]] = []
    busy = problem(503, "database_unavailable")
    on_retry = lambda *retry: retries.append(retry)  # noqa: E731
    with staged(busy, busy, EMPTY_PAGE, retries=3, on_retry=on_retry) as (server, fake):
        assert fake.find_recording_by_sha256(SHA) is None
    assert [s.path for s in server.seen] == [f"/v1/recordings?sha256={SHA}&limit=1"] * 3
    assert [attempt for attempt, _, _ in retries] == [1, 2]
    assert "503 database_unavailable" in retries[0][2]
    assert all(s.headers["Authorization"] == "Bearer k" for s in server.seen)


def test_429_is_retried_no_sooner_than_retry_after() -> None:
    limited = problem(429, "rate_limited", **{"Retry-After": "1"})
    with staged(limited, EMPTY_PAGE) as (server, fake):
        started = time.monotonic()
        assert fake.find_recording_by_sha256(SHA) is None
        waited = time.monotonic() - started
    assert len(server.seen) == 2
    assert waited >= 0.95  # the server's Retry-After, not the (tiny) backoff


def test_the_retries_run_out_on_a_service_that_stays_down() -> None:
    # A proxy's page, not problem+json: still an ApiError, with the text as detail.
    down = Answer(502, b"<html>Bad Gateway</html>", {"Content-Type": "text/html"})
    with staged(down, retries=2) as (server, fake), pytest.raises(ApiError) as raised:
        fake.get_recording(uuid.UUID(int=1))
    assert len(server.seen) == 3
    assert (raised.value.status, raised.value.code) == (502, "http_502")
    assert "Bad Gateway" in raised.value.detail


def test_a_client_error_is_not_retried() -> None:
    with staged(problem(400, "malformed_body")) as (server, fake), pytest.raises(ApiError):
        fake.find_recording_by_sha256(SHA)
    assert len(server.seen) == 1


def test_an_upload_is_retried_whole_under_the_same_idempotency_key(client: C3DSimClient) -> None:
    # The staged server fails the upload twice, then answers with a real recording.
    recording = client.upload_recording(REFERENCE)
    stored = Answer.json(201, recording.model_dump(mode="json"))
    busy, in_use = problem(503, "database_unavailable"), problem(409, "idempotency_key_in_use")
    with staged(busy, in_use, stored) as (server, fake):
        upload = fake.upload(REFERENCE, {"subject": "anna"})
    assert upload.created and upload.recording == recording
    posts = server.seen
    assert [s.method for s in posts] == ["POST"] * 3
    keys = {s.headers["Idempotency-Key"] for s in posts}
    assert len(keys) == 1 and uuid.UUID(keys.pop())
    # Each attempt carried the whole file and the same fields.
    content = REFERENCE.read_bytes()
    assert all(content in s.body and b'name="subject"' in s.body for s in posts)
    assert len({len(s.body) for s in posts}) == 1


def test_a_refused_connection_is_retried_then_reported() -> None:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]  # closed when the block ends: nobody listens there
    retries: list[int] = []
    with (
        C3DSimClient(
            f"http://127.0.0.1:{port}", "k", retries=2, backoff=FAST_BACKOFF,
            on_retry=lambda attempt, *_: retries.append(attempt),
        ) as fake,
        pytest.raises(TransportError) as raised,
    ):  # fmt: skip
        fake.get_recording(uuid.UUID(int=1))
    assert retries == [1, 2]
    assert "ConnectError" in str(raised.value)


def test_waiting_asks_the_server_to_hold_the_answer_and_gives_up_at_the_timeout() -> None:
    # This server ignores Prefer: the client must poll at a modest pace, not spin.
    queued = Answer.json(200, _comparison("queued"))
    with staged(queued) as (server, fake), pytest.raises(WaitTimeout) as raised:
        fake.wait_for_comparison(uuid.UUID(int=7), timeout_s=2.5, poll_s=5)
    assert raised.value.status == "queued"
    assert 2 <= len(server.seen) <= 4
    assert server.seen[0].headers["Prefer"] == "wait=2.5"
