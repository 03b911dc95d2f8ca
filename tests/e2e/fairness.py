"""The scenario the fairness test and benchmark share: tenant A floods, tenant B uploads.

A keeps ``hostile`` uploads of files that spin the reader in flight; B uploads
distinct valid gait files from the corpus one after another and times each.
"""

from __future__ import annotations

import csv
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx

from tests.e2e.client import keyed_client

# Stack settings: 2 slots, one per tenant, so A's flood leaves B one; 3 of A's
# uploads may wait behind the one being read.
FAIR_ENV = {
    "C3DSIM_PARSE_SLOTS": "2",
    "C3DSIM_PARSE_SLOTS_PER_TENANT": "1",
    "C3DSIM_PARSE_QUEUE_PER_TENANT": "3",
    "C3DSIM_PARSE_FLOOR_S": "3",
    "C3DSIM_PARSE_S_PER_MB": "0.5",
}


def gait_files(corpus: Path, count: int) -> list[Path]:
    """Distinct, valid gait trials of the corpus (by its INDEX.tsv), smallest first."""
    with open(corpus / "INDEX.tsv", newline="") as handle:
        rows = list(csv.DictReader(handle, delimiter="\t"))
    seen: set[str] = set()
    picked: list[tuple[int, str]] = []
    for row in rows:
        notes = row["movement_notes"].lower()
        if (
            ("gait" in notes or "walk" in notes)
            and row["loads_ezc3d"] == "strict"
            and row["processor"] != "MIPS"
            and not row["derived_or_rewritten"]
            and int(row["bytes"]) < 1_500_000
            and row["blob_sha1"] not in seen
        ):
            seen.add(row["blob_sha1"])
            picked.append((int(row["bytes"]), row["path"]))
    return [corpus / path for _, path in sorted(picked)[:count]]


@dataclass
class Flood:
    """Tenant A's uploads in flight, each in its own thread; their answers when done."""

    answers: list[httpx.Response] = field(default_factory=list)
    threads: list[threading.Thread] = field(default_factory=list)

    def in_flight(self) -> int:
        return sum(thread.is_alive() for thread in self.threads)


@contextmanager
def flooding(url: str, key: str, files: list[bytes]) -> Iterator[Flood]:
    flood = Flood()
    lock = threading.Lock()

    def send(index: int, data: bytes) -> None:
        with keyed_client(url, key, timeout_s=120) as client:
            response = client.post("/v1/recordings", files={"file": (f"hostile-{index}.c3d", data)})
        with lock:
            flood.answers.append(response)

    for index, data in enumerate(files):
        thread = threading.Thread(target=send, args=(index, data), daemon=True)
        flood.threads.append(thread)
        thread.start()
    try:
        yield flood
    finally:
        for thread in flood.threads:
            thread.join(120)


def timed_uploads(client: httpx.Client, paths: list[Path]) -> list[tuple[float, httpx.Response]]:
    """Upload each file in turn; (seconds, response) for each."""
    out = []
    for path in paths:
        started = time.perf_counter()
        with open(path, "rb") as handle:
            response = client.post("/v1/recordings", files={"file": (path.name, handle)})
        out.append((time.perf_counter() - started, response))
    return out
