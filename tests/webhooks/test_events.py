"""The result URL a webhook payload carries."""

from __future__ import annotations

import uuid

from services.webhooks.events import result_url

ID = uuid.UUID("00000000-0000-0000-0000-00000000002a")


def test_the_result_url_is_absolute_under_the_public_url_and_a_path_without_one() -> None:
    path = f"/v1/comparisons/{ID}"
    assert result_url(ID) == path
    assert result_url(ID, "https://c3dsim.lab.example/") == "https://c3dsim.lab.example" + path
