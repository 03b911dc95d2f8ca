"""Storing uploads once per tenant, and finding them again."""

from __future__ import annotations

import os
import threading
import uuid
from pathlib import Path

import pytest
from sqlalchemy import Engine, delete, func, select
from sqlalchemy.orm import Session

from services.c3d import C3DError, ReaderSandbox, Recording
from services.c3d.arrays import recording_from_npz
from services.c3d.errors import NotC3D
from services.db.models import DEFAULT_TENANT_ID, RecordingRow, TenantRow
from services.errors import InvalidCursor
from services.recordings import (
    RecordingMeta,
    get_recording,
    list_recordings,
    store_upload,
)
from services.storage import LocalBlobStore, Upload, original_key
from tests.reading import SAMPLE01, WALKING, upload_of


class CountingBlobStore(LocalBlobStore):
    """A real store that counts the blobs written to it."""

    def __init__(self, root: Path) -> None:
        super().__init__(root)
        self.writes: list[str] = []

    def put_file(self, key: str, local_path: Path) -> None:
        self.writes.append(key)
        super().put_file(key, local_path)

    def put_bytes(self, key: str, data: bytes) -> None:
        self.writes.append(key)
        super().put_bytes(key, data)


class CountingReader:
    def __init__(self, sandbox: ReaderSandbox) -> None:
        self.sandbox = sandbox
        self.reads = 0

    def read(self, path: str | os.PathLike[str]) -> Recording:
        self.reads += 1
        return self.sandbox.read(path)


def _store(
    session: Session,
    blobs: LocalBlobStore,
    sandbox: ReaderSandbox | CountingReader,
    upload: Upload,
    *,
    tenant_id: uuid.UUID = DEFAULT_TENANT_ID,
    meta: RecordingMeta | None = None,
) -> tuple[RecordingRow, bool]:
    return store_upload(
        session=session,
        blobs=blobs,
        sandbox=sandbox,
        tenant_id=tenant_id,
        upload=upload,
        filename=upload.path.name,
        meta=meta or RecordingMeta(),
    )


def _files_under(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()] if root.exists() else []


def test_an_upload_is_stored_as_original_arrays_and_row(
    session: Session, blobs: LocalBlobStore, sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> None:
    path = corpus / SAMPLE01 / "Eb015pi.c3d"
    upload = upload_of(path, tmp_path)
    meta = RecordingMeta(subject="EB", session="s1", trial="15", tags=("c3d.org", "walk"))

    row, created = _store(session, blobs, sandbox, upload, meta=meta)

    assert created
    read = sandbox.read(path)
    assert (row.frames, row.rate_hz, row.units) == (450, read.rate_hz, "mm")
    assert row.markers == list(read.labels) and len(row.markers) == 26
    assert (row.subject, row.session, row.trial, row.tags) == (
        "EB",
        "s1",
        "15",
        ["c3d.org", "walk"],
    )
    assert row.sha256 == upload.sha256 and row.size_bytes == path.stat().st_size
    assert row.reader == "ezc3d" and row.arrays_key.startswith(f"arrays/{upload.sha256}/ezc3d-")
    assert blobs.read_bytes(original_key(upload.sha256)) == path.read_bytes()
    stored = recording_from_npz(blobs.read_bytes(row.arrays_key))
    assert stored.positions_mm.tobytes() == read.positions_mm.tobytes()
    missing = read.missing_per_marker()
    assert row.gap_summary["missing_share"] == pytest.approx(missing.sum() / (450 * 26))
    assert [m["missing_frames"] for m in row.gap_summary["per_marker"]] == missing.tolist()
    assert row.summary["frames"] == 450
    assert get_recording(session=session, tenant_id=DEFAULT_TENANT_ID, recording_id=row.id) is row


def test_duplicate_upload_returns_existing_recording_without_parsing_or_writing(
    session: Session, sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> None:
    blobs = CountingBlobStore(tmp_path / "blobs")
    reader = CountingReader(sandbox)
    path = corpus / SAMPLE01 / "Eb015pr.c3d"
    first, created = _store(session, blobs, reader, upload_of(path, tmp_path))
    assert created and reader.reads == 1 and len(blobs.writes) == 2

    again, created_again = _store(session, blobs, reader, upload_of(path, tmp_path))

    assert again.id == first.id and not created_again
    assert reader.reads == 1 and len(blobs.writes) == 2


def test_another_tenant_gets_its_own_row_over_the_same_blobs(
    session: Session, sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> None:
    other = TenantRow(name="other")
    session.add(other)
    session.flush()
    blobs = CountingBlobStore(tmp_path / "blobs")
    upload = upload_of(corpus / SAMPLE01 / "Eb015vi.c3d", tmp_path)

    mine, _ = _store(session, blobs, sandbox, upload)
    theirs, created = _store(session, blobs, sandbox, upload, tenant_id=other.id)

    assert created and theirs.id != mine.id and theirs.tenant_id == other.id
    assert theirs.arrays_key == mine.arrays_key
    assert len(blobs.writes) == 2  # the original and the arrays, once
    assert get_recording(session=session, tenant_id=other.id, recording_id=mine.id) is None


def test_a_file_that_is_not_c3d_leaves_no_blob_and_no_row(
    session: Session, blobs: LocalBlobStore, sandbox: ReaderSandbox, tmp_path: Path
) -> None:
    notes = tmp_path / "notes.c3d"
    notes.write_bytes(b"these are my notes, not a motion capture\n" * 20)
    before = session.scalar(select(func.count()).select_from(RecordingRow))

    with pytest.raises(C3DError) as raised:
        _store(session, blobs, sandbox, upload_of(notes, tmp_path / "uploads"))

    assert isinstance(raised.value, NotC3D)
    assert _files_under(blobs.root) == []
    assert session.scalar(select(func.count()).select_from(RecordingRow)) == before


def test_listing_filters_and_pages_newest_first(
    session: Session, blobs: LocalBlobStore, sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> None:
    files = [
        (corpus / SAMPLE01 / "Eb015pi.c3d", RecordingMeta(subject="EB", session="a", tags=("x",))),
        (
            corpus / SAMPLE01 / "Eb015pr.c3d",
            RecordingMeta(subject="EB", session="b", tags=("x", "y")),
        ),
        (corpus / SAMPLE01 / "Eb015vi.c3d", RecordingMeta(subject="EB", session="a")),
        (corpus / WALKING / "Walking_Hybrid_1_3.c3d", RecordingMeta(subject="QW", tags=("y",))),
        (corpus / WALKING / "Walking_Hybrid_1_4.c3d", RecordingMeta(subject="QW", session="a")),
    ]
    rows = [_store(session, blobs, sandbox, upload_of(p, tmp_path), meta=m)[0] for p, m in files]
    newest_first = [row.id for row in reversed(rows)]

    def ids(**filters: object) -> list[uuid.UUID]:
        page = list_recordings(session=session, tenant_id=DEFAULT_TENANT_ID, **filters)  # type: ignore[arg-type]
        return [row.id for row in page.items]

    assert ids() == newest_first
    assert ids(subject="EB") == [rows[2].id, rows[1].id, rows[0].id]
    assert ids(session_name="a") == [rows[4].id, rows[2].id, rows[0].id]
    assert ids(tag="y") == [rows[3].id, rows[1].id]
    assert ids(subject="EB", tag="x", session_name="b") == [rows[1].id]
    assert ids(sha256=rows[3].sha256) == [rows[3].id]
    assert ids(subject="nobody") == []

    seen: list[uuid.UUID] = []
    cursor: str | None = None
    pages = 0
    while True:
        page = list_recordings(session=session, tenant_id=DEFAULT_TENANT_ID, cursor=cursor, limit=2)
        seen += [row.id for row in page.items]
        pages += 1
        cursor = page.next_cursor
        if cursor is None:
            break
    assert seen == newest_first and pages == 3

    with pytest.raises(InvalidCursor):
        list_recordings(session=session, tenant_id=DEFAULT_TENANT_ID, cursor="not-a-cursor")


def test_a_concurrent_upload_of_the_same_file_returns_the_winners_row(
    engine: Engine, blobs: LocalBlobStore, sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> None:
    # Real commits on two connections: the loser's existence check cannot see
    # the winner's uncommitted row, so it reaches the unique index and waits.
    upload = upload_of(corpus / SAMPLE01 / "Eb015vr.c3d", tmp_path)
    with Session(engine, expire_on_commit=False) as setup:
        tenant = TenantRow(name=f"race-{uuid.uuid4()}")
        setup.add(tenant)
        setup.commit()
    try:
        with Session(engine) as winner_session:
            winner, _ = _store(winner_session, blobs, sandbox, upload, tenant_id=tenant.id)
            winner_id = winner.id
            outcome: dict[str, object] = {}

            def lose() -> None:
                with Session(engine) as loser_session:
                    row, created = _store(
                        loser_session, blobs, sandbox, upload, tenant_id=tenant.id
                    )
                    outcome.update(id=row.id, created=created)
                    loser_session.commit()

            loser = threading.Thread(target=lose)
            loser.start()
            loser.join(1.0)
            assert loser.is_alive(), "the second insert should wait for the first transaction"
            winner_session.commit()
            loser.join(30)
        assert outcome == {"id": winner_id, "created": False}
    finally:
        with Session(engine) as cleanup:
            cleanup.execute(delete(RecordingRow).where(RecordingRow.tenant_id == tenant.id))
            cleanup.execute(delete(TenantRow).where(TenantRow.id == tenant.id))
            cleanup.commit()
