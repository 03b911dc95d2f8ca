"""Uploading recordings over HTTP, deduplication, finding them, and the original bytes."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.c3d import read_c3d
from tests.e2e.client import assert_problem, upload
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(120)


def test_upload_returns_what_was_read_from_the_file(
    recordings: dict[str, dict[str, Any]], reference_file: Path
) -> None:
    body = recordings["reference"]
    recording = read_c3d(reference_file)
    assert body["sha256"] == hashlib.sha256(reference_file.read_bytes()).hexdigest()
    assert body["size_bytes"] == reference_file.stat().st_size
    assert body["filename"] == reference_file.name
    assert body["frames"] == recording.frames
    assert body["rate_hz"] == recording.rate_hz
    assert body["units"] == recording.units
    assert body["markers"] == list(recording.labels)
    missing = recording.missing_per_marker()
    assert [m["missing_frames"] for m in body["gap_summary"]["per_marker"]] == missing.tolist()
    assert body["subject"] == "athlete-7"
    assert body["session"] == "2026-12-01"
    assert body["tags"] == ["gait", "barefoot"]


def test_first_upload_answers_201_with_location(
    api: httpx.Client, stack: Stack, tmp_path: Path, reference_file: Path
) -> None:
    # Bytes nobody uploaded before: the sample with one byte appended past its data.
    fresh = tmp_path / "fresh.c3d"
    fresh.write_bytes(reference_file.read_bytes() + b"\0")
    response = upload(api, fresh, data={"metadata": '{"lab": "north", "height_cm": 181}'})
    assert response.status_code == 201, response.text
    body = response.json()
    assert response.headers["location"] == f"/v1/recordings/{body['id']}"
    assert body["metadata"] == {"lab": "north", "height_cm": 181}
    assert f"originals/{body['sha256'][:2]}/{body['sha256']}" in stack.blob_files()


def test_duplicate_upload_returns_existing_recording(
    api: httpx.Client, stack: Stack, recordings: dict[str, dict[str, Any]], reference_file: Path
) -> None:
    blobs = stack.blob_files()
    again = upload(api, reference_file, data={"subject": "someone else"})
    assert again.status_code == 200, again.text
    assert again.json()["id"] == recordings["reference"]["id"]
    assert again.json()["subject"] == "athlete-7"  # the existing recording, not a copy
    assert stack.blob_files() == blobs
    same = api.get("/v1/recordings", params={"sha256": recordings["reference"]["sha256"]})
    assert [item["id"] for item in same.json()["items"]] == [recordings["reference"]["id"]]


def test_get_recording_by_id(api: httpx.Client, recordings: dict[str, dict[str, Any]]) -> None:
    reference = recordings["reference"]
    response = api.get(f"/v1/recordings/{reference['id']}")
    assert response.status_code == 200
    assert response.json() == reference


def test_file_download_returns_the_original_bytes(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], candidate_file: Path
) -> None:
    candidate = recordings["candidate"]
    with api.stream("GET", f"/v1/recordings/{candidate['id']}/file") as response:
        assert response.status_code == 200
        assert response.headers["content-type"] == "application/octet-stream"
        digest = hashlib.sha256()
        for chunk in response.iter_bytes():
            digest.update(chunk)
    assert digest.hexdigest() == candidate["sha256"]
    assert digest.hexdigest() == hashlib.sha256(candidate_file.read_bytes()).hexdigest()


def test_list_recordings_filters_by_subject_session_tag_and_sha256(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    reference, candidate = recordings["reference"]["id"], recordings["candidate"]["id"]

    def ids(**params: str) -> list[str]:
        response = api.get("/v1/recordings", params=params)
        assert response.status_code == 200, response.text
        return [item["id"] for item in response.json()["items"]]

    assert ids(subject="athlete-7") == [reference]
    assert ids(session="2026-12-01") == [reference]
    assert ids(tag="barefoot") == [reference]
    assert set(ids(tag="gait")) == {reference, candidate}
    assert ids(sha256=recordings["candidate"]["sha256"].upper()) == [candidate]
    assert ids(subject="nobody") == []


def test_list_recordings_pages_with_a_cursor(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    seen: list[str] = []
    cursor = None
    for _ in range(100):
        params = {"limit": "1", **({"cursor": cursor} if cursor else {})}
        page = api.get("/v1/recordings", params=params).json()
        assert len(page["items"]) <= 1
        seen += [item["id"] for item in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    everything = [item["id"] for item in api.get("/v1/recordings?limit=500").json()["items"]]
    assert seen == everything  # newest first, no repeats, none skipped
    assert {recordings["reference"]["id"], recordings["candidate"]["id"]} <= set(seen)


def test_a_cursor_that_was_not_handed_out_is_refused(api: httpx.Client) -> None:
    body = assert_problem(api.get("/v1/recordings", params={"cursor": "bogus"}), 422)
    assert body["errors"][0]["field"] == "cursor"


def test_upload_without_a_file_names_the_field(api: httpx.Client) -> None:
    response = api.post("/v1/recordings", files={"subject": (None, "x")})
    body = assert_problem(response, 422)
    assert body["errors"][0]["field"] == "file"


def test_metadata_that_is_not_a_json_object_names_the_field(
    api: httpx.Client, stack: Stack, reference_file: Path
) -> None:
    blobs = stack.blob_files()
    body = assert_problem(upload(api, reference_file, data={"metadata": "[1, 2]"}), 422)
    assert body["errors"][0]["field"] == "metadata"
    assert stack.blob_files() == blobs
    assert stack.upload_temp_files() == []


def test_an_upload_that_is_not_multipart_is_refused(api: httpx.Client) -> None:
    response = api.post("/v1/recordings", content=b"C3D?", headers={"content-type": "text/plain"})
    assert_problem(response, 415, "unsupported_media_type")
