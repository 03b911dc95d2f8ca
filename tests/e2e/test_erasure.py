"""Deleting: a recording goes with its original and arrays; a subject goes everywhere.

Each test uploads synthetic recordings of its own (unique bytes), so the blobs
it expects gone are shared with nobody else's test.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

from services.db.session import make_engine, make_session_factory
from services.erasure import collect_orphans
from services.storage import LocalBlobStore, original_key
from services.synth import synth_rowing, write_synth
from tests.e2e.client import assert_problem, compare_ids, upload
from tests.e2e.db import rows_containing
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(120)

Uploader = Callable[..., dict[str, Any]]


@pytest.fixture
def synthetic(tmp_path: Path) -> Uploader:
    """Upload a synthetic recording (unique to ``seed``) as ``client``; its JSON."""

    def make(client: httpx.Client, seed: int, **data: Any) -> dict[str, Any]:
        path = tmp_path / f"synth-{seed}.c3d"
        write_synth(path, synth_rowing(strokes=2, noise_mm=1.0, seed=seed))
        response = upload(client, path, data=data)
        assert response.status_code == 201, response.text
        body: dict[str, Any] = response.json()
        return body

    return make


def blob_keys(recording: dict[str, Any], stack: Stack) -> set[str]:
    """The original's key and the arrays' key(s) of a recording, as stored."""
    arrays = {k for k in stack.blob_files() if k.startswith(f"arrays/{recording['sha256']}/")}
    assert arrays, "no arrays stored"
    return {original_key(recording["sha256"]), *arrays}


def test_delete_removes_the_row_the_original_and_the_arrays(
    api: httpx.Client, stack: Stack, synthetic: Uploader
) -> None:
    doomed = synthetic(api, 9101)
    kept = synthetic(api, 9102)
    doomed_blobs, kept_blobs = blob_keys(doomed, stack), blob_keys(kept, stack)
    assert doomed_blobs <= stack.blob_files()

    response = api.delete(f"/v1/recordings/{doomed['id']}")
    assert response.status_code == 204, response.text

    assert_problem(api.get(f"/v1/recordings/{doomed['id']}"), 404, "recording_not_found")
    assert_problem(api.get(f"/v1/recordings/{doomed['id']}/file"), 404)
    assert doomed["id"] not in {r["id"] for r in api.get("/v1/recordings").json()["items"]}
    assert not doomed_blobs & stack.blob_files()
    assert kept_blobs <= stack.blob_files()
    assert_problem(api.delete(f"/v1/recordings/{doomed['id']}"), 404)  # gone is gone


def test_comparisons_keep_their_numbers_and_say_the_recording_is_gone(
    api: httpx.Client, synthetic: Uploader
) -> None:
    reference, candidate = synthetic(api, 9201), synthetic(api, 9202)
    before = compare_ids(api, reference["id"], candidate["id"])
    assert before["status"] == "succeeded"

    assert api.delete(f"/v1/recordings/{reference['id']}").status_code == 204

    after = api.get(f"/v1/comparisons/{before['id']}").json()
    assert after["reference_deleted"] is True and after["reference_id"] is None
    assert after["candidate_deleted"] is False and after["candidate_id"] == candidate["id"]
    assert after["status"] == "succeeded"
    assert after["indicators"] == before["indicators"]
    assert after["result"] == before["result"]
    listed = api.get("/v1/comparisons", params={"recording_id": candidate["id"]}).json()
    assert [c["id"] for c in listed["items"]] == [before["id"]]
    # A new comparison of the deleted recording is refused.
    again = api.post(
        "/v1/comparisons", json={"reference_id": reference["id"], "candidate_id": candidate["id"]}
    )
    assert_problem(again, 404, "recording_not_found")


def test_a_blob_shared_with_another_tenant_stays_until_its_last_recording_goes(
    api: httpx.Client, other_tenant_api: httpx.Client, stack: Stack, synthetic: Uploader
) -> None:
    mine = synthetic(api, 9301)
    path_bytes = api.get(f"/v1/recordings/{mine['id']}/file").content
    theirs = other_tenant_api.post("/v1/recordings", files={"file": ("same.c3d", path_bytes)})
    assert theirs.status_code == 201, theirs.text
    shared = blob_keys(mine, stack)

    assert other_tenant_api.delete(f"/v1/recordings/{theirs.json()['id']}").status_code == 204
    assert shared <= stack.blob_files()
    assert api.get(f"/v1/recordings/{mine['id']}/file").content == path_bytes

    assert api.delete(f"/v1/recordings/{mine['id']}").status_code == 204
    assert not shared & stack.blob_files()


def test_erasing_a_subject_removes_their_recordings_and_their_name_everywhere(
    api: httpx.Client,
    other_tenant_api: httpx.Client,
    stack: Stack,
    synthetic: Uploader,
    recordings: dict[str, dict[str, Any]],
) -> None:
    name = "Erasmus Q. Subjectson"
    first = synthetic(api, 9401, subject=name, session="s1")
    second = synthetic(api, 9402, subject=name, tags="erg")
    bystander = synthetic(
        api,
        9403,
        subject="someone else",
        tags=f"erg,{name}",
        metadata=f'{{"coach": "{name}", "lab": "north", "team": ["{name}", "x"]}}',
    )
    elsewhere = synthetic(other_tenant_api, 9404, subject=name)  # another tenant's: not ours
    compared = compare_ids(api, first["id"], bystander["id"])
    assert compared["status"] == "succeeded"
    gone_blobs = blob_keys(first, stack) | blob_keys(second, stack)

    response = api.post("/v1/erasures", json={"subject": name})
    assert response.status_code == 200, response.text
    assert response.json() == {"recordings_deleted": 2, "blobs_deleted": len(gone_blobs)}

    for recording in (first, second):
        assert_problem(api.get(f"/v1/recordings/{recording['id']}"), 404)
    assert api.get("/v1/recordings", params={"subject": name}).json()["items"] == []
    assert not gone_blobs & stack.blob_files()
    left = api.get(f"/v1/recordings/{bystander['id']}").json()
    assert left["tags"] == ["erg"]
    assert left["metadata"] == {"lab": "north", "team": ["x"]}
    # The name is nowhere in the database but in the other tenant's own row.
    hits = rows_containing(stack.database_url, name)
    assert [(table, row["id"]) for table, _, row in hits] == [("recordings", elsewhere["id"])]
    assert other_tenant_api.get(f"/v1/recordings/{elsewhere['id']}").status_code == 200
    # The comparison keeps its numbers; the request log never saw the name.
    after = api.get(f"/v1/comparisons/{compared['id']}").json()
    assert after["reference_deleted"] and after["indicators"] == compared["indicators"]
    assert name not in stack.api_log.read_text()
    # The other recordings of the tenant are untouched.
    assert api.get(f"/v1/recordings/{recordings['reference']['id']}").status_code == 200


def test_erasing_an_unknown_subject_deletes_nothing(api: httpx.Client) -> None:
    response = api.post("/v1/erasures", json={"subject": "nobody by this name"})
    assert response.json() == {"recordings_deleted": 0, "blobs_deleted": 0}
    assert_problem(api.post("/v1/erasures", json={"subject": ""}), 422, "validation_error")


def test_collect_orphans_deletes_old_blobs_no_recording_refers_to(
    api: httpx.Client, stack: Stack, recordings: dict[str, dict[str, Any]]
) -> None:
    blobs = LocalBlobStore(stack.blobs_dir)
    old_orphan, young_orphan = "originals/ff/" + "f" * 64, "arrays/" + "e" * 64 + "/x-1.npz"
    for key in (old_orphan, young_orphan):
        blobs.put_bytes(key, b"left behind by a crash")
    hours_ago = time.time() - 7200
    os.utime(blobs.path(old_orphan), (hours_ago, hours_ago))
    referenced = stack.blob_files() - {old_orphan, young_orphan}

    engine = make_engine(stack.database_url)
    try:
        with make_session_factory(engine)() as session:
            assert collect_orphans(blobs, session) == [old_orphan]
            assert stack.blob_files() == referenced | {young_orphan}
            assert collect_orphans(blobs, session, min_age_s=0) == [young_orphan]
    finally:
        engine.dispose()
    assert stack.blob_files() == referenced
    done = compare_ids(api, recordings["reference"]["id"], recordings["candidate"]["id"])
    assert done["status"] == "succeeded"
