"""The JSON log line: its exact text, as the standard library's encoder writes it."""

from __future__ import annotations

import json
import logging
import uuid
from datetime import UTC, datetime

from services.logs import ContextFilter, JsonFormatter, log_context


def test_a_line_is_json_dumps_of_the_record_with_its_extras_and_context() -> None:
    comparison_id = uuid.uuid4()
    record = logging.LogRecord(
        "c3dsim.api.request", logging.INFO, __file__, 1, "%s %s %s", ("GET", "/v1/é", 200), None
    )
    extras = {"path": "/v1/é", "status": 200, "duration_ms": 1.25, "comparison": comparison_id}
    record.__dict__.update(extras)
    with log_context(request_id="r-1"):
        assert ContextFilter().filter(record)
    line = JsonFormatter().format(record)
    expected = {
        "ts": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
        "level": "INFO",
        "logger": "c3dsim.api.request",
        "msg": "GET /v1/é 200",
        **extras,
        "request_id": "r-1",
    }
    # The same text, byte for byte: non-ASCII as it is, a UUID by str(), ", " and ": ".
    assert line == json.dumps(expected, default=str, ensure_ascii=False)
    assert json.loads(line)["comparison"] == str(comparison_id)
    assert "\n" not in line
