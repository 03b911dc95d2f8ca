"""An outside client of the API description: schemathesis, every check, against the real stack.

The description is fetched from the running API, as a client generator would,
with two things left out so that no fuzzed URL can send traffic off the
machine: the webhook routes and every ``callback_url``. The fuzz tenant then
has no webhook and no callback, and the test checks afterwards that not one
delivery was written for it. Bounded by a fixed seed, examples per operation
and a time budget; any failure of any check fails the test, with
schemathesis's report (each failure with a curl line to reproduce it).
"""

from __future__ import annotations

import copy
import json
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text

from services.settings import to_sqlalchemy_url
from tests.e2e.client import make_key
from tests.e2e.conftest import SAMPLE
from tests.e2e.stack import REPO, Stack

pytestmark = pytest.mark.timeout(400)

FUZZ_TENANT = "fuzz"
MAX_EXAMPLES = 8
TIME_BUDGET_S = 100
SEED = 20261217
# The stateful checks need resources that schemathesis could not make through
# links alone; `all` still runs them where it can.
CHECKS = "all"


def without_outbound_urls(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` without the webhook routes and without any ``callback_url`` property."""
    trimmed = copy.deepcopy(spec)
    trimmed["paths"] = {
        path: item for path, item in trimmed["paths"].items() if not path.startswith("/v1/webhooks")
    }

    def strip(node: Any) -> None:
        if isinstance(node, dict):
            properties = node.get("properties")
            if isinstance(properties, dict) and properties.pop("callback_url", None) is not None:
                required = node.get("required")
                if isinstance(required, list) and "callback_url" in required:
                    required.remove("callback_url")
            for value in node.values():
                strip(value)
        elif isinstance(node, list):
            for value in node:
                strip(value)

    strip(trimmed)
    assert "callback_url" not in json.dumps(trimmed)
    return trimmed


def _failures(report: str) -> str:
    """The report's failures without the request bodies (a fuzzed upload is megabytes)."""
    kept = [
        line[:300]
        for line in report.splitlines()
        if not line.lstrip().startswith(("curl ", "⚠️", "st replay"))
    ]
    return "\n".join(kept)[-20000:]


def _count(stack: Stack, sql: str) -> int:
    engine = create_engine(to_sqlalchemy_url(stack.database_url))
    try:
        with engine.connect() as connection:
            return int(connection.execute(text(sql), {"tenant": FUZZ_TENANT}).scalar_one())
    finally:
        engine.dispose()


def test_schemathesis_finds_no_failure_with_every_check(
    stack: Stack, corpus: Path, tmp_path: Path
) -> None:
    key = make_key(stack.database_url, FUZZ_TENANT)
    sample = corpus / SAMPLE
    spec = httpx.get(f"{stack.url}/openapi.json", timeout=30).json()
    spec_file = tmp_path / "openapi.json"
    spec_file.write_text(json.dumps(without_outbound_urls(spec)))
    command = [
        str(Path(sys.executable).parent / "st"),
        "run",
        str(spec_file),
        "--url",
        stack.url,
        "--checks",
        CHECKS,
        "--header",
        f"Authorization: Bearer {key}",
        "--max-examples",
        str(MAX_EXAMPLES),
        "--max-time",
        str(TIME_BUDGET_S),
        "--seed",
        str(SEED),
        "--workers",
        "1",
        "--request-timeout",
        "40",
        "--no-color",
        "--report",
        "junit",
        "--report-junit-path",
        str(tmp_path / "junit.xml"),
    ]
    environment = {
        **os.environ,
        "SCHEMATHESIS_HOOKS": "tests.e2e.schemathesis_hooks",
        "C3DSIM_FUZZ_C3D": str(sample / "Eb015pi.c3d"),
        "C3DSIM_FUZZ_FILES": os.pathsep.join(
            str(sample / n) for n in ("Eb015pi.c3d", "Eb015vr.c3d")
        ),
        "C3DSIM_FUZZ_URL": stack.url,
        "C3DSIM_FUZZ_KEY": key,
        "PYTHONPATH": str(REPO),
    }
    done = subprocess.run(
        command, cwd=tmp_path, env=environment, capture_output=True, text=True, timeout=360
    )
    report = done.stdout + done.stderr
    (tmp_path / "schemathesis.txt").write_text(report)
    summary = re.search(r"Test cases:\s*\n\s*(.+)", report)
    print(f"schemathesis: {summary.group(1) if summary else report[-2000:]}")
    assert done.returncode == 0, _failures(report)
    assert summary is not None and "generated" in summary.group(1), report[-3000:]
    # Nothing could have left the machine: no webhook, no callback, no delivery.
    tenant = "SELECT id FROM tenants WHERE name = :tenant"
    assert (
        _count(stack, f"SELECT count(*) FROM webhook_endpoints WHERE tenant_id IN ({tenant})") == 0
    )
    assert (
        _count(stack, f"SELECT count(*) FROM webhook_deliveries WHERE tenant_id IN ({tenant})") == 0
    )
    assert (
        _count(
            stack,
            f"SELECT count(*) FROM comparisons WHERE callback_url IS NOT NULL "
            f"AND tenant_id IN ({tenant})",
        )
        == 0
    )
