"""``/v1/webhooks`` and comparison callbacks end to end: uvicorn, a Celery worker,
PostgreSQL, Redis, and a receiver on 127.0.0.1, all real processes."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from standardwebhooks import Webhook

from tests.e2e.client import PROBLEM, keyed_client, make_key, upload, wait_for
from tests.e2e.stack import running_stack
from tests.webhooks.receiver import Receiver, receiving

SAMPLE = "kineticstoolkit/data/c3d_test_suite/Sample01"
EVENTS = ["comparison.succeeded", "comparison.failed"]


@pytest.fixture(scope="module")
def guarded_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    """A stack with the allow-list off (the default)."""
    with (
        running_stack(tmp_path_factory.mktemp("webhooks-off")) as stack,
        keyed_client(stack.url, make_key(stack.database_url)) as client,
    ):
        yield client


@pytest.fixture(scope="module")
def loopback_api(tmp_path_factory: pytest.TempPathFactory) -> Iterator[httpx.Client]:
    """A stack whose allow-list admits 127.0.0.1, scanning for due deliveries often."""
    env = {"C3DSIM_WEBHOOK_ALLOW_HOSTS": "127.0.0.1", "C3DSIM_SWEEP_INTERVAL_S": "0.5"}
    with (
        running_stack(tmp_path_factory.mktemp("webhooks-on"), env=env) as stack,
        keyed_client(stack.url, make_key(stack.database_url)) as client,
    ):
        yield client


def _wait_for_requests(receiver: Receiver, count: int, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while len(receiver.requests) < count:
        if time.monotonic() > deadline:
            raise AssertionError(f"{len(receiver.requests)} of {count} deliveries arrived")
        time.sleep(0.05)


@pytest.mark.timeout(120)
def test_with_the_allow_list_off_internal_urls_are_refused_and_never_called(
    guarded_api: httpx.Client, corpus: Path
) -> None:
    with receiving(200) as receiver:
        port = receiver.port
        internal = [
            f"http://127.0.0.1:{port}/hook",
            f"http://[::1]:{port}/hook",
            "http://169.254.169.254/latest/meta-data/",
            "http://10.0.0.1/hook",
            f"http://localhost:{port}/hook",
        ]
        for url in internal:
            response = guarded_api.post("/v1/webhooks", json={"url": url, "event_types": EVENTS})
            assert response.status_code == 422, (url, response.text)
            assert response.headers["content-type"] == PROBLEM
            body = response.json()
            assert body["code"] == "unsafe_url"
            assert [e["field"] for e in body["errors"]] == ["url"]
        reference = upload(guarded_api, corpus / SAMPLE / "Eb015pi.c3d").json()
        candidate = upload(guarded_api, corpus / SAMPLE / "Eb015vr.c3d").json()
        for url in internal:
            response = guarded_api.post(
                "/v1/comparisons",
                json={
                    "reference_id": reference["id"],
                    "candidate_id": candidate["id"],
                    "callback_url": url,
                },
            )
            assert response.status_code == 422, (url, response.text)
            assert [e["field"] for e in response.json()["errors"]] == ["callback_url"]
        assert guarded_api.get("/v1/webhooks").json() == {"items": []}
        time.sleep(0.5)  # nothing is in flight, but give a stray request time to land
        assert len(receiver.requests) == 0


@pytest.mark.timeout(60)
def test_an_endpoint_is_registered_read_rotated_and_deleted(guarded_api: httpx.Client) -> None:
    url = "http://93.184.215.14/hook"  # public, never called: nothing is enqueued for it here
    created = guarded_api.post("/v1/webhooks", json={"url": url, "event_types": EVENTS})
    assert created.status_code == 201, created.text
    endpoint = created.json()
    assert endpoint["secret"].startswith("whsec_")
    Webhook(endpoint["secret"])  # a valid Standard Webhooks secret
    read = guarded_api.get(f"/v1/webhooks/{endpoint['id']}").json()
    assert "secret" not in read
    assert read["url"] == url
    assert "secret" not in guarded_api.get("/v1/webhooks").json()["items"][0]
    rotated = guarded_api.post(f"/v1/webhooks/{endpoint['id']}/rotate-secret").json()
    assert rotated["secret"].startswith("whsec_") and rotated["secret"] != endpoint["secret"]
    assert guarded_api.get(f"/v1/webhooks/{endpoint['id']}/deliveries").json() == {"items": []}
    bad = guarded_api.post("/v1/webhooks", json={"url": url, "event_types": ["batch.started"]})
    assert bad.status_code == 422
    ftp = guarded_api.post("/v1/webhooks", json={"url": "ftp://x.example/", "event_types": EVENTS})
    assert ftp.status_code == 422
    assert guarded_api.delete(f"/v1/webhooks/{endpoint['id']}").status_code == 204
    gone = guarded_api.get(f"/v1/webhooks/{endpoint['id']}")
    assert gone.status_code == 404
    assert gone.json()["code"] == "webhook_not_found"


@pytest.mark.timeout(120)
def test_a_finished_comparison_is_delivered_signed_to_endpoints_and_its_callback(
    loopback_api: httpx.Client, corpus: Path
) -> None:
    with receiving(500, 200) as hooks, receiving(200) as callback:
        created = loopback_api.post("/v1/webhooks", json={"url": hooks.url, "event_types": EVENTS})
        assert created.status_code == 201, created.text
        endpoint = created.json()
        reference = upload(loopback_api, corpus / SAMPLE / "Eb015pi.c3d").json()
        candidate = upload(loopback_api, corpus / SAMPLE / "Eb015vr.c3d").json()
        posted = loopback_api.post(
            "/v1/comparisons",
            json={
                "reference_id": reference["id"],
                "candidate_id": candidate["id"],
                "callback_url": callback.url,
            },
        )
        assert posted.status_code == 202, posted.text
        comparison = wait_for(loopback_api, posted.json()["id"])
        assert comparison["status"] == "succeeded"
        # The 500 is retried by the worker's scan of the schedule (backoff up to 5 s).
        _wait_for_requests(hooks, 2)
        _wait_for_requests(callback, 1)
    first, second = hooks.requests
    assert first.headers["webhook-id"] == second.headers["webhook-id"]
    event = Webhook(endpoint["secret"]).verify(second.body, second.headers)
    assert event["type"] == "comparison.succeeded"
    data = event["data"]
    assert data["comparison_id"] == comparison["id"]
    assert data["status"] == "succeeded"
    assert data["url"] == f"/v1/comparisons/{comparison['id']}"
    assert data["indicators"]["pearson"] == pytest.approx(comparison["indicators"]["pearson"])
    assert b'"comparison.succeeded"' in callback.requests[0].body
    deliveries = loopback_api.get(f"/v1/webhooks/{endpoint['id']}/deliveries").json()["items"]
    (delivery,) = deliveries
    assert delivery["status"] == "delivered"
    assert [a["status_code"] for a in delivery["attempt_log"]] == [500, 200]
