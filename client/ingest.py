"""Ingest a folder of C3D files: each file stored once, a rerun carries on where one stopped.

For each ``*.c3d`` (any case) under the root: its SHA-256, then the service is
asked whether it holds a recording of those bytes (``GET
/v1/recordings?sha256=``) and only if not is the file uploaded, with the
metadata its path gives. Nothing is kept locally: the service's recordings are
the record of what is done, so an ingest stopped at any point (Ctrl-C, a kill,
a crash) and run again skips what was stored and uploads the rest. An upload
in flight when the process died is stored or not, never half (the API parses
and commits an upload whole).

Every file ends as one ``FileOutcome``:

- ``uploaded``: stored by this run;
- ``skipped``: already stored (earlier run, another client, or the same bytes
  at another path of this run, which is stored once);
- ``rejected``: the API refused the file (4xx: not C3D, truncated, too large,
  invalid metadata), with its problem's ``code`` and ``detail``;
- ``failed``: could not be done now (network, 5xx, retries exhausted, file
  unreadable): a rerun will try again.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

from client.client import C3DSimClient
from client.errors import ApiError, ClientError
from client.pattern import PathPattern

Outcome = Literal["uploaded", "skipped", "rejected", "failed"]
OUTCOMES: Final[tuple[Outcome, ...]] = ("uploaded", "skipped", "rejected", "failed")
EXTENSION: Final = ".c3d"


@dataclass(frozen=True, slots=True)
class FileOutcome:
    """What became of one file; ``path`` is relative to the root, with ``/``."""

    path: str
    outcome: Outcome
    sha256: str | None = None
    recording_id: str | None = None
    reason: str | None = None
    status: int | None = None
    code: str | None = None
    duplicate_of: str | None = None


@dataclass(slots=True)
class IngestSummary:
    root: str
    files_found: int = 0
    outcomes: list[FileOutcome] = field(default_factory=list)
    # Paths the pattern did not match: uploaded all the same, without path metadata.
    unmatched_pattern: list[str] = field(default_factory=list)
    interrupted: bool = False
    elapsed_s: float = 0.0

    def of(self, outcome: Outcome) -> list[FileOutcome]:
        return [o for o in self.outcomes if o.outcome == outcome]

    @property
    def counts(self) -> dict[str, int]:
        counts: dict[str, int] = {name: len(self.of(name)) for name in OUTCOMES}
        counts["not_done"] = self.files_found - len(self.outcomes)
        return counts

    @property
    def ok(self) -> bool:
        """Nothing failed and nothing was left undone (rejections are answers, not failures)."""
        counts = self.counts
        return counts["failed"] == 0 and counts["not_done"] == 0 and not self.interrupted

    def to_dict(self) -> dict[str, Any]:
        def entries(outcome: Outcome) -> list[dict[str, Any]]:
            return [
                {k: v for k, v in asdict(o).items() if v is not None and k != "outcome"}
                for o in self.of(outcome)
            ]

        return {
            "root": self.root,
            "files_found": self.files_found,
            "counts": self.counts,
            "interrupted": self.interrupted,
            "elapsed_s": round(self.elapsed_s, 3),
            **{name: entries(name) for name in OUTCOMES},
            "unmatched_pattern": list(self.unmatched_pattern),
        }


def find_c3d_files(root: Path) -> list[Path]:
    """Every ``*.c3d`` file under ``root`` (the extension in any case), sorted by path."""
    found = []
    # Symlinked folders are not followed: a link loop would never end.
    for folder, _, names in os.walk(root):
        for name in names:
            path = Path(folder, name)
            if path.suffix.lower() == EXTENSION and path.is_file():
                found.append(path)
    return sorted(found, key=lambda p: p.relative_to(root).as_posix())


def sha256_of(path: Path) -> str:
    with open(path, "rb") as file:
        return hashlib.file_digest(file, "sha256").hexdigest()


def ingest(
    client: C3DSimClient,
    root: Path,
    *,
    pattern: PathPattern | None = None,
    tags: Sequence[str] = (),
    jobs: int = 4,
    on_outcome: Callable[[FileOutcome], None] | None = None,
    on_found: Callable[[int], None] | None = None,
) -> IngestSummary:
    """Store every C3D file under ``root`` not stored yet; what became of each.

    Checks the key with one request first (a refused key raises ``ApiError``
    before any file is read). ``on_found`` is called with the number of files
    once they are listed, ``on_outcome`` with each file's outcome as it is
    decided (both in the calling thread). Ctrl-C stops it: uploads under way
    finish, the rest is left for the next run (``interrupted`` is then set).
    """
    started = time.monotonic()
    summary = IngestSummary(root=str(root))
    next(iter(client.list_recordings(page_size=1)), None)
    files = find_c3d_files(root)
    summary.files_found = len(files)
    if on_found is not None:
        on_found(len(files))
    relative = {path: path.relative_to(root).as_posix() for path in files}
    metadata: dict[Path, dict[str, Any]] = {}
    for path in files:
        found = pattern.metadata(relative[path]) if pattern is not None else {}
        if found is None:
            summary.unmatched_pattern.append(relative[path])
            found = {}
        if tags:
            found["tags"] = list(dict.fromkeys([*found.get("tags", []), *tags]))
        metadata[path] = found

    def record(outcome: FileOutcome) -> None:
        # Only the calling thread records: the pool's threads return outcomes.
        summary.outcomes.append(outcome)
        if on_outcome is not None:
            on_outcome(outcome)

    pool = ThreadPoolExecutor(max_workers=max(1, jobs), thread_name_prefix="ingest")
    try:
        hashes = _hash_all(pool, files, relative, record)
        by_sha: dict[str, list[Path]] = {}
        for path, sha in hashes.items():
            by_sha.setdefault(sha, []).append(path)
        futures: dict[Future[FileOutcome], list[Path]] = {}
        for sha, paths in by_sha.items():
            first = paths[0]
            future = pool.submit(_store, client, first, relative[first], sha, metadata[first])
            futures[future] = paths
        for future in as_completed(futures):
            outcome = future.result()
            record(outcome)
            for twin in futures[future][1:]:
                record(_duplicate(outcome, relative[twin]))
    except KeyboardInterrupt:
        summary.interrupted = True
        # Queued files are left for the next run; those being uploaded
        # finish (the interpreter waits for the pool's threads at exit).
        pool.shutdown(wait=False, cancel_futures=True)
    else:
        pool.shutdown(wait=True)
    summary.outcomes.sort(key=lambda o: o.path)
    summary.elapsed_s = time.monotonic() - started
    return summary


def _hash_all(
    pool: ThreadPoolExecutor,
    files: Iterable[Path],
    relative: Mapping[Path, str],
    record: Callable[[FileOutcome], None],
) -> dict[Path, str]:
    """The SHA-256 of each readable file, in the files' order; unreadable ones recorded failed."""
    futures = {path: pool.submit(sha256_of, path) for path in files}
    hashes: dict[Path, str] = {}
    for path, future in futures.items():
        try:
            hashes[path] = future.result()
        except OSError as exc:
            record(FileOutcome(relative[path], "failed", reason=f"cannot read the file: {exc}"))
    return hashes


def _store(
    client: C3DSimClient, path: Path, relative: str, sha: str, metadata: dict[str, Any]
) -> FileOutcome:
    """Upload ``path`` unless the service holds its bytes already."""
    try:
        existing = client.find_recording_by_sha256(sha)
        if existing is not None:
            return FileOutcome(relative, "skipped", sha, str(existing.id), reason="already stored")
        # The relative path as the filename: where in the archive it came from.
        upload = client.upload(path, metadata, filename=relative)
    except ApiError as exc:
        # 4xx is the service's answer about this file; anything else (5xx, or
        # a transient status whose retries ran out) may go better next time.
        outcome: Outcome = "rejected" if 400 <= exc.status < 500 and not exc.transient else "failed"
        return FileOutcome(
            relative, outcome, sha, reason=exc.detail or exc.title, status=exc.status, code=exc.code
        )
    except ClientError as exc:
        return FileOutcome(relative, "failed", sha, reason=str(exc))
    except OSError as exc:
        return FileOutcome(relative, "failed", sha, reason=f"cannot read the file: {exc}")
    recording_id = str(upload.recording.id)
    if upload.created:
        return FileOutcome(relative, "uploaded", sha, recording_id)
    # Stored between our question and the upload (another client, or our own
    # earlier attempt whose answer was lost).
    return FileOutcome(relative, "skipped", sha, recording_id, reason="already stored")


def _duplicate(first: FileOutcome, path: str) -> FileOutcome:
    """The outcome of a file with the same bytes as ``first`` (not sent again)."""
    outcome: Outcome = "skipped" if first.outcome in ("uploaded", "skipped") else first.outcome
    reason = f"same bytes as {first.path}"
    if first.outcome in ("rejected", "failed") and first.reason:
        reason = f"{first.reason} ({reason})"
    return FileOutcome(
        path,
        outcome,
        first.sha256,
        first.recording_id,
        reason=reason,
        status=first.status,
        code=first.code,
        duplicate_of=first.path,
    )
