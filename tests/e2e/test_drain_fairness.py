"""Batch items still run while interactive comparisons stream without a gap.

A worker takes ``interactive`` before ``batch``, and a drain keeps its child
for as long as interactive ids keep coming; what lets a batch item in is the
drain's hand-on after its share (``C3DSIM_DRAIN_MAX_COMPARISONS``), placed
behind the oldest batch message (``broker.drain``). Here more clients than
the worker has processes post comparisons back to back, so that the pending
list is never empty, and a batch created meanwhile must complete before they
stop.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.e2e.client import keyed_client, make_key, wait_for_batch
from tests.e2e.stack import Stack, running_stack
from tests.faults.conftest import upload_pair

CLIENTS = 6  # three per worker process: ids always wait
BATCH_PAIRS = 30

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    # A small share, so that the test needs few comparisons to show the hand-on.
    env = {"C3DSIM_DRAIN_MAX_COMPARISONS": "4", "C3DSIM_SWEEP_INTERVAL_S": "0.5"}
    with running_stack(tmp_path_factory.mktemp("drain"), env=env) as running:
        yield running


def test_a_batch_completes_while_interactive_comparisons_stream_continuously(
    stack: Stack, corpus: Path
) -> None:
    key = make_key(stack.database_url)
    with keyed_client(stack.url, key) as api:
        reference_id, candidate_id = upload_pair(api, corpus)
    pair = {"reference_id": reference_id, "candidate_id": candidate_id}

    stop = threading.Event()
    finished: list[tuple[float, str]] = []  # (when, status) of each interactive comparison
    errors: list[str] = []

    def stream() -> None:
        with keyed_client(stack.url, key) as client:
            while not stop.is_set():
                posted = client.post("/v1/comparisons", json=pair)
                if posted.status_code != 202:
                    errors.append(posted.text)
                    return
                done = client.get(posted.headers["location"], headers={"Prefer": "wait=20"})
                finished.append((time.monotonic(), done.json()["status"]))

    threads = [threading.Thread(target=stream, daemon=True) for _ in range(CLIENTS)]
    for thread in threads:
        thread.start()
    try:
        # The stream is flowing before the batch is asked for.
        deadline = time.monotonic() + 60
        while len(finished) < 20:
            assert time.monotonic() < deadline and not errors, errors
            time.sleep(0.05)
        with keyed_client(stack.url, key) as api:
            created = api.post("/v1/batches", json={"pairs": [pair] * BATCH_PAIRS})
            assert created.status_code == 202, created.text
            batch_started = time.monotonic()
            done = wait_for_batch(api, created.json()["id"], timeout_s=240)
            batch_ended = time.monotonic()
        assert done["counts"]["succeeded"] == BATCH_PAIRS, done["counts"]
    finally:
        stop.set()
        for thread in threads:
            thread.join(30)
    assert not errors, errors
    assert {status for _, status in finished} == {"succeeded"}
    # Interactive work never stopped while the batch ran: in each fifth of its
    # span, comparisons finished.
    span = (batch_ended - batch_started) / 5
    for fifth in range(5):
        start = batch_started + fifth * span
        assert any(start <= when < start + span for when, _ in finished), fifth
    # And it was the drains' hand-on that let the batch items in.
    handed_to_batch = stack.wait_for_log(
        "worker",
        lambda r: r.get("msg") == "drain ended" and r.get("outcome") == "handed on to batch",
    )
    assert handed_to_batch
