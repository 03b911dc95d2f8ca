"""Batches end to end: real PostgreSQL, Redis, uvicorn, a Celery worker and a webhook receiver.

The recordings are small synthetic C3D files (written with ezc3d), so that a
2,000-comparison batch takes tens of seconds on two cores, not minutes.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.batches import current_reader_versions
from services.c3d.write import write_c3d
from services.comparison_runs import ALGORITHM_VERSION
from tests.e2e.client import (
    assert_problem,
    compare_ids,
    keyed_client,
    make_key,
    upload,
    wait_for,
    wait_for_batch,
)
from tests.e2e.db import run_sql
from tests.e2e.stack import Stack, running_stack
from tests.webhooks.receiver import Receiver, receiving

BATCH_SIZE = 2_000
FAILING_PAIRS = 10  # pairs of recordings that share no marker label
MAX_ITEMS = 2_500  # the stack's C3DSIM_BATCH_MAX_ITEMS: a 413 needs only 2,501 pairs
LABELS = ["LASI", "RASI", "LKNE", "RKNE", "LANK"]


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    env = {
        "C3DSIM_WEBHOOK_ALLOW_HOSTS": "127.0.0.1",
        "C3DSIM_SWEEP_INTERVAL_S": "0.5",
        "C3DSIM_BATCH_MAX_ITEMS": str(MAX_ITEMS),
    }
    with running_stack(tmp_path_factory.mktemp("batches"), env=env) as running:
        yield running


@pytest.fixture(scope="module")
def api(stack: Stack) -> Iterator[httpx.Client]:
    with keyed_client(stack.url, make_key(stack.database_url)) as client:
        yield client


@pytest.fixture(scope="module")
def other_api(stack: Stack) -> Iterator[httpx.Client]:
    with keyed_client(stack.url, make_key(stack.database_url, "lab-b")) as client:
        yield client


def _synthetic(path: Path, labels: list[str], seed: int, frames: int = 120) -> Path:
    """A small walking-like recording: each marker moves on its own smooth path."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 2.0 * np.pi, frames)[:, None]
    phase = np.arange(len(labels))[None, :]
    positions = np.stack(
        [
            1000.0 * t / (2 * np.pi) + 10.0 * np.sin(t + phase),
            200.0 * phase + 15.0 * np.cos(t + phase),
            900.0 + 30.0 * np.sin(2 * t + phase),
        ],
        axis=-1,
    )
    positions += rng.normal(0.0, 0.5, positions.shape)
    write_c3d(path, positions, labels, 100.0)
    return path


def _upload(api: httpx.Client, path: Path, **data: str) -> dict[str, Any]:
    response = upload(api, path, data=data)
    assert response.status_code in (200, 201), response.text
    body: dict[str, Any] = response.json()
    return body


@pytest.fixture(scope="module")
def recordings(api: httpx.Client, tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """Reference and candidate with the same markers, and one sharing none of them."""
    base = tmp_path_factory.mktemp("batch-files")
    other_labels = [f"X{i}" for i in range(len(LABELS))]
    return {
        "reference": _upload(api, _synthetic(base / "ref.c3d", LABELS, 1))["id"],
        "candidate": _upload(api, _synthetic(base / "cand.c3d", LABELS, 2))["id"],
        "unrelated": _upload(api, _synthetic(base / "other.c3d", other_labels, 3))["id"],
    }


def _wait_for_requests(receiver: Receiver, count: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(receiver.requests) < count:
        if time.monotonic() > deadline:
            raise AssertionError(f"{len(receiver.requests)} of {count} deliveries arrived")
        time.sleep(0.1)


def test_a_2000_pair_batch_completes_with_counts_that_add_up_and_one_webhook(
    stack: Stack, api: httpx.Client, recordings: dict[str, str]
) -> None:
    with receiving(200) as receiver:
        hook = api.post(
            "/v1/webhooks", json={"url": receiver.url, "event_types": ["batch.completed"]}
        )
        assert hook.status_code == 201, hook.text
        # Every 200th pair cannot be compared: the recordings share no label.
        pairs = [
            {
                "reference_id": recordings["reference"],
                "candidate_id": recordings[
                    "unrelated" if i % (BATCH_SIZE // FAILING_PAIRS) == 7 else "candidate"
                ],
            }
            for i in range(BATCH_SIZE)
        ]
        created = api.post("/v1/batches", json={"pairs": pairs})
        assert created.status_code == 202, created.text
        batch = created.json()
        assert created.headers["location"] == f"/v1/batches/{batch['id']}"
        assert batch["kind"] == "compare" and batch["total"] == BATCH_SIZE

        # Interactive work is not queued behind the batch: asked for after all
        # 2,000 items were queued, it ends while the batch is still running.
        interactive = compare_ids(api, recordings["candidate"], recordings["reference"])
        assert interactive["status"] == "succeeded"
        during = api.get(f"/v1/batches/{batch['id']}").json()
        assert during["status"] == "running", during["counts"]

        done = wait_for_batch(api, batch["id"], timeout_s=300.0)
        counts = done["counts"]
        assert counts == {
            "queued": 0,
            "running": 0,
            "succeeded": BATCH_SIZE - FAILING_PAIRS,
            "failed": FAILING_PAIRS,
        }
        assert counts["succeeded"] + counts["failed"] == done["total"] == BATCH_SIZE
        assert done["progress"] == 1.0 and done["finished_at"] is not None

        _wait_for_requests(receiver, 1)
        # Further sweeps and deliveries have had their chance to send a second one.
        time.sleep(3.0)
        assert len(receiver.requests) == 1
        event = json.loads(receiver.requests[0].body)
        assert event["type"] == "batch.completed"
        assert event["data"] == {
            "batch_id": batch["id"],
            "kind": "compare",
            "total": BATCH_SIZE,
            "succeeded": BATCH_SIZE - FAILING_PAIRS,
            "failed": FAILING_PAIRS,
            "url": f"/v1/batches/{batch['id']}",
        }
        assert api.delete(f"/v1/webhooks/{hook.json()['id']}").status_code == 204

    # Every comparison of the batch ended, and every success has its result
    # under the current algorithm version.
    rows = run_sql(
        stack.database_url,
        """
        SELECT c.status, c.error_code, count(r.id) AS results
        FROM batch_items i JOIN comparisons c ON c.id = i.comparison_id
        LEFT JOIN comparison_results r
            ON r.comparison_id = c.id AND r.algorithm_version = :version
        WHERE i.batch_id = :batch GROUP BY c.status, c.error_code
        """,
        batch=batch["id"],
        version=ALGORITHM_VERSION,
    )
    assert sorted(tuple(row) for row in rows) == [
        ("failed", "no_common_markers", 0),
        ("succeeded", None, BATCH_SIZE - FAILING_PAIRS),
    ]


def test_a_recompute_batch_keeps_the_old_result_beside_the_current_one(
    stack: Stack, api: httpx.Client, tmp_path: Path
) -> None:
    reference = _upload(api, _synthetic(tmp_path / "r.c3d", LABELS, 11), subject="recompute-me")
    candidate = _upload(api, _synthetic(tmp_path / "c.c3d", LABELS, 12))
    comparisons = [compare_ids(api, reference["id"], candidate["id"]) for _ in range(3)]
    ids = [c["id"] for c in comparisons]
    # As if computed before c3dsim-2 existed: the result (a day older) and the
    # comparison both say paper-1.
    run_sql(
        stack.database_url,
        """
        UPDATE comparison_results
        SET algorithm_version = 'paper-1', computed_at = computed_at - interval '1 day',
            result = jsonb_set(result::jsonb, '{algorithm_version}', '"paper-1"')::json,
            pearson = 0.5
        WHERE comparison_id = ANY(CAST(:ids AS uuid[]))
        """,
        ids=ids,
    )
    run_sql(
        stack.database_url,
        "UPDATE comparisons SET algorithm_version = 'paper-1', pearson = 0.5 "
        "WHERE id = ANY(CAST(:ids AS uuid[]))",
        ids=ids,
    )
    assert api.get(f"/v1/comparisons/{ids[0]}").json()["algorithm_version"] == "paper-1"

    created = api.post(
        "/v1/batches", json={"selection": {"subject": "recompute-me", "older_than_current": True}}
    )
    assert created.status_code == 202, created.text
    assert created.json()["kind"] == "recompute" and created.json()["total"] == 3
    done = wait_for_batch(api, created.json()["id"], timeout_s=60.0)
    assert done["counts"]["succeeded"] == 3

    for comparison_id in ids:
        comparison = wait_for(api, comparison_id)
        assert comparison["status"] == "succeeded"
        assert comparison["algorithm_version"] == ALGORITHM_VERSION
        assert comparison["result"]["algorithm_version"] == ALGORITHM_VERSION
        assert comparison["indicators"]["pearson"] != 0.5  # the new numbers are current

        listed = api.get(f"/v1/comparisons/{comparison_id}/results")
        assert listed.status_code == 200, listed.text
        items = listed.json()["items"]
        assert [i["algorithm_version"] for i in items] == [ALGORITHM_VERSION, "paper-1"]
        assert [i["current"] for i in items] == [True, False]
        assert items[0]["computed_at"] > items[1]["computed_at"]
        assert items[0]["indicators"]["pearson"] == comparison["indicators"]["pearson"]

        old = api.get(f"/v1/comparisons/{comparison_id}/results/paper-1")
        assert old.status_code == 200, old.text
        assert old.json()["current"] is False
        assert old.json()["result"]["algorithm_version"] == "paper-1"
        assert old.json()["indicators"]["pearson"] == 0.5
        current = api.get(f"/v1/comparisons/{comparison_id}/results/{ALGORITHM_VERSION}")
        assert current.json()["current"] is True
        assert current.json()["result"] == comparison["result"]

    assert_problem(api.get(f"/v1/comparisons/{ids[0]}/results/paper-0"), 404, "result_not_found")

    # Nothing is outdated any more: an empty batch, complete at once.
    again = api.post(
        "/v1/batches", json={"selection": {"subject": "recompute-me", "older_than_current": True}}
    )
    assert again.status_code == 202, again.text
    assert again.json()["total"] == 0 and again.json()["status"] == "completed"

    # A batch remembers its selection; erasing the subject removes the name from it.
    assert api.post("/v1/erasures", json={"subject": "recompute-me"}).status_code == 200
    for batch_id in (created.json()["id"], again.json()["id"]):
        kept = api.get(f"/v1/batches/{batch_id}").json()
        assert "recompute-me" not in json.dumps(kept)
        assert kept["request"] == {"selection": {"older_than_current": True}}


def test_a_selection_with_options_makes_new_comparisons_of_the_same_pairs(
    stack: Stack, api: httpx.Client, tmp_path: Path
) -> None:
    # Seeds of their own: the same bytes would be the same stored recording.
    reference = _upload(api, _synthetic(tmp_path / "r.c3d", LABELS, 31), subject="realign-me")
    candidate = _upload(api, _synthetic(tmp_path / "c.c3d", LABELS, 32))
    before = [compare_ids(api, reference["id"], candidate["id"]) for _ in range(2)]
    options = {"time": {"mode": "lag"}, "space": {"mode": "translation"}}

    created = api.post(
        "/v1/batches", json={"selection": {"subject": "realign-me"}, "options": options}
    )
    assert created.status_code == 202, created.text
    batch = created.json()
    assert (batch["kind"], batch["total"]) == ("compare", 2)
    assert batch["request"]["selection"] == {"subject": "realign-me"}
    assert wait_for_batch(api, batch["id"], timeout_s=60.0)["counts"]["succeeded"] == 2

    listed = api.get(
        "/v1/comparisons", params={"recording_id": reference["id"], "limit": 50}
    ).json()["items"]
    assert len(listed) == 4
    made = [c for c in listed if c["id"] not in {b["id"] for b in before}]
    assert len(made) == 2
    for comparison in made:
        full = wait_for(api, comparison["id"])
        assert full["result"]["options"]["time"]["mode"] == "lag"
        assert full["result"]["alignment"]["time"]["mode"] == "lag"
    # The selected comparisons are left as they were.
    for old in before:
        again = api.get(f"/v1/comparisons/{old['id']}").json()
        assert again["result"] == old["result"] and again["finished_at"] == old["finished_at"]

    refused = api.post("/v1/batches", json={"reparse": {"outdated": True}, "options": options})
    assert_problem(refused, 422, "validation_error")


def test_a_reparse_batch_parses_outdated_recordings_again_and_recomputes_their_comparisons(
    stack: Stack, api: httpx.Client, tmp_path: Path
) -> None:
    recording = _upload(api, _synthetic(tmp_path / "old.c3d", LABELS, 21), subject="reparse-me")
    partner = _upload(api, _synthetic(tmp_path / "partner.c3d", LABELS, 22))
    before = compare_ids(api, recording["id"], partner["id"])
    current = current_reader_versions()[recording["reader"]]
    # As if an older ezc3d had parsed it: another version, and a frame count it got wrong.
    (old_key,) = run_sql(
        stack.database_url,
        "UPDATE recordings SET reader_version = '0.0.1', frames = 1 WHERE id = :id "
        "RETURNING arrays_key",
        id=recording["id"],
    )[0]
    created = api.post(
        "/v1/batches",
        json={"reparse": {"subject": "reparse-me", "outdated": True, "recompute": True}},
    )
    assert created.status_code == 202, created.text
    assert created.json()["kind"] == "reparse" and created.json()["total"] == 1
    done = wait_for_batch(api, created.json()["id"], timeout_s=60.0)
    # The recording, then its one comparison, added to the batch as it went.
    assert done["total"] == 2, done
    assert done["counts"] == {"queued": 0, "running": 0, "succeeded": 2, "failed": 0}

    after = api.get(f"/v1/recordings/{recording['id']}").json()
    assert after["reader_version"] == current
    assert after["frames"] == recording["frames"]  # read from the file again
    ((arrays_key,),) = run_sql(
        stack.database_url, "SELECT arrays_key FROM recordings WHERE id = :id", id=recording["id"]
    )
    assert arrays_key == old_key  # the same reader and version as at upload: the same blob
    assert (stack.blobs_dir / arrays_key).is_file()

    again = wait_for(api, before["id"])
    assert again["status"] == "succeeded"
    assert again["finished_at"] > before["finished_at"]
    assert again["indicators"] == before["indicators"]  # the same arrays, the same numbers


def test_batches_are_validated_and_isolated_per_tenant(
    api: httpx.Client, other_api: httpx.Client, recordings: dict[str, str]
) -> None:
    good = {"reference_id": recordings["reference"], "candidate_id": recordings["candidate"]}
    missing = str(uuid.uuid4())
    bad = api.post(
        "/v1/batches",
        json={"pairs": [good, {"reference_id": recordings["reference"], "candidate_id": missing}]},
    )
    body = assert_problem(bad, 422, "invalid_batch")
    assert body["errors"][0]["field"] == "pairs.1.candidate_id"

    # Another tenant's recordings are not found either.
    theirs = other_api.post("/v1/batches", json={"pairs": [good]})
    assert (
        assert_problem(theirs, 422, "invalid_batch")["errors"][0]["field"] == "pairs.0.reference_id"
    )

    options = api.post("/v1/batches", json={"pairs": [good], "options": {"method": "nope"}})
    assert_problem(options, 422)
    both = api.post("/v1/batches", json={"pairs": [good], "selection": {"status": "failed"}})
    assert_problem(both, 422, "validation_error")
    too_many = api.post("/v1/batches", json={"pairs": [good] * (MAX_ITEMS + 1)})
    assert assert_problem(too_many, 413, "batch_too_large")["limit"] == MAX_ITEMS

    created = api.post(
        "/v1/batches", json={"pairs": [good]}, headers={"Idempotency-Key": "batch-once"}
    )
    assert created.status_code == 202, created.text
    replay = api.post(
        "/v1/batches", json={"pairs": [good]}, headers={"Idempotency-Key": "batch-once"}
    )
    assert replay.status_code == 202 and replay.headers["idempotent-replayed"] == "true"
    assert replay.json()["id"] == created.json()["id"]

    batch_id = created.json()["id"]
    assert_problem(other_api.get(f"/v1/batches/{batch_id}"), 404, "batch_not_found")
    assert batch_id not in [b["id"] for b in other_api.get("/v1/batches").json()["items"]]
    listed = api.get("/v1/batches", params={"limit": 500}).json()["items"]
    assert batch_id in [b["id"] for b in listed]
    comparison = listed[0]
    assert comparison["id"] == batch_id  # newest first
