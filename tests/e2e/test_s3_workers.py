"""Two workers with their own scratch directories and the S3 backend share one batch.

The API and both workers reach the blobs only through S3 (moto's standalone
server over real HTTP): nothing is written under either data directory's
``blobs``. Every comparison of the batch is computed exactly once, by one of the
two, and its result is the one computed here in-process from the same files,
as the local backend computes it.
"""

from __future__ import annotations

import itertools
import json
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from services.analysis.pipeline import analyse
from services.c3d import read_c3d
from services.options import parse_options
from tests.conftest import CORPUS
from tests.e2e.client import keyed_client, make_key, upload, wait_for_batch
from tests.e2e.db import run_sql
from tests.e2e.stack import Stack, running_stack
from tests.s3server import create_bucket, running_moto, s3_environment

pytestmark = pytest.mark.timeout(300)

FILES = [
    *(f"c3d-parser/tests/data/Sydney/dynamic/S4-AMGait0{i}.c3d" for i in range(3, 8)),
    *(f"c3dio/tests/c3d_org_samples/sample_26/Walking_Hybrid_1_{i}.c3d" for i in range(1, 6)),
]
OPTIONS: dict[str, Any] = {"cycles": {"mode": "auto"}, "space": {"mode": "rigid"}}
ROUNDS = 3  # each ordered pair three times: 120 comparisons


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, list[Path]]]:
    base = tmp_path_factory.mktemp("s3-workers")
    with running_moto() as endpoint:
        create_bucket(endpoint, "c3dsim-test")
        env = {**s3_environment(endpoint, "c3dsim-test", "blobs"), "C3DSIM_LOG_LEVEL": "DEBUG"}
        with running_stack(base, env=env, worker_concurrency=1) as running:
            # The second worker, as on another host: its own scratch directory.
            scratch = base / "second-host"
            scratch.mkdir()
            first_log = running.worker_log
            assert running.environment is not None
            running.environment = {**running.environment, "C3DSIM_DATA_DIR": str(scratch)}
            running.start_worker(concurrency=1)
            yield running, [first_log, running.worker_log]


def _finished_items(log: Path) -> Counter[str]:
    """Batch items this worker finished, by item id, from its JSON log lines."""
    found: Counter[str] = Counter()
    for line in log.read_text(errors="replace").splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict) and record.get("msg") == "batch item finished":
            found[str(record["request_id"]).removeprefix("batch-item:")] += 1
    return found


def test_two_workers_on_s3_share_a_batch_and_do_each_comparison_once(
    stack: tuple[Stack, list[Path]], report: Callable[[str], None]
) -> None:
    running, worker_logs = stack
    with keyed_client(running.url, make_key(running.database_url)) as api:
        ids = {}
        for path in FILES:
            response = upload(api, CORPUS / path)
            assert response.status_code == 201, response.text
            ids[path] = response.json()["id"]
        pairs = [
            {"reference_id": ids[a], "candidate_id": ids[b]}
            for group in (FILES[:5], FILES[5:])
            for a, b in itertools.permutations(group, 2)
        ] * ROUNDS
        created = api.post("/v1/batches", json={"pairs": pairs, "options": OPTIONS})
        assert created.status_code == 202, created.text
        batch = wait_for_batch(api, created.json()["id"], timeout_s=240)

    assert batch["total"] == len(pairs) == 120
    assert batch["counts"]["succeeded"] == 120 and batch["counts"]["failed"] == 0

    # Exactly once: one claim and one result per comparison, one finished item
    # per batch item across both workers, and both took a share.
    rows = run_sql(
        running.database_url,
        """
        SELECT c.id, c.attempts, c.reference_id, c.candidate_id, r.result
        FROM batch_items AS i
        JOIN comparisons AS c ON c.id = i.comparison_id
        JOIN comparison_results AS r ON r.comparison_id = c.id
        WHERE i.batch_id = :batch_id
        """,
        batch_id=batch["id"],
    )
    assert len(rows) == 120 and {row.attempts for row in rows} == {1}
    per_worker = [_finished_items(log) for log in worker_logs]
    done = per_worker[0] + per_worker[1]
    assert len(done) == 120 and set(done.values()) == {1}
    assert all(len(items) > 0 for items in per_worker), [len(i) for i in per_worker]

    # Nothing went to local disk: the blobs are in the bucket.
    assert not (running.data_dir / "blobs").exists()
    assert not (worker_logs[1].parent / "second-host" / "blobs").exists()

    # The results are those the local backend computes from the same files.
    by_id = {value: key for key, value in ids.items()}
    recordings = {path: read_c3d(CORPUS / path) for path in FILES}
    options = parse_options(OPTIONS)
    expected: dict[tuple[str, str], dict[str, Any]] = {}
    for row in rows:
        key = (by_id[str(row.reference_id)], by_id[str(row.candidate_id)])
        if key not in expected:
            expected[key] = analyse(recordings[key[0]], recordings[key[1]], options).to_dict()
        assert row.result == expected[key], key
    assert len(expected) == 40
    report(
        f"two workers on S3: 120 comparisons, {len(per_worker[0])} and {len(per_worker[1])} "
        "by each, every one once, results equal to the in-process ones"
    )
