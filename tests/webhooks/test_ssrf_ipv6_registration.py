"""IPv6 forms of internal addresses are refused at registration, on the real stack."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.e2e.client import PROBLEM, upload
from tests.webhooks.test_api import SAMPLE, guarded_api  # noqa: F401  (the fixture)
from tests.webhooks.test_ssrf_ipv6 import CASES

EVENTS = ["comparison.succeeded"]
REPORTED = ["http://[64:ff9b::7f00:1]/", "http://[2002:7f00:1::]/", "http://[::127.0.0.1]/"]
URLS = REPORTED + [f"http://[{v6}]:8080/hook" for _, _, v6 in CASES]


@pytest.mark.timeout(180)
def test_embedded_internal_addresses_are_422_for_webhooks_and_callbacks(
    guarded_api: httpx.Client,  # noqa: F811
    corpus: Path,
) -> None:
    reference = upload(guarded_api, corpus / SAMPLE / "Eb015pi.c3d").json()
    candidate = upload(guarded_api, corpus / SAMPLE / "Eb015vr.c3d").json()
    for url in URLS:
        response = guarded_api.post("/v1/webhooks", json={"url": url, "event_types": EVENTS})
        assert response.status_code == 422, (url, response.text)
        assert response.headers["content-type"] == PROBLEM
        body = response.json()
        assert body["code"] == "unsafe_url"
        assert [e["field"] for e in body["errors"]] == ["url"]
        assert "C3DSIM_WEBHOOK_ALLOW_HOSTS" in body["detail"]
        callback = guarded_api.post(
            "/v1/comparisons",
            json={
                "reference_id": reference["id"],
                "candidate_id": candidate["id"],
                "callback_url": url,
            },
        )
        assert callback.status_code == 422, (url, callback.text)
        assert [e["field"] for e in callback.json()["errors"]] == ["callback_url"]
    assert guarded_api.get("/v1/webhooks").json() == {"items": []}
