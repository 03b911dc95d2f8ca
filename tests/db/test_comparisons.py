"""Requesting, running, finding and listing comparisons, on real recordings."""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, sessionmaker

from services.analysis.pipeline import analyse
from services.c3d import ReaderSandbox, read_c3d
from services.comparison_results import get_curves
from services.comparisons import (
    ALGORITHM_VERSION,
    INTERNAL_ERROR,
    create_comparison,
    get_comparison,
    get_current_result,
    list_comparisons,
    run_comparison,
)
from services.db.models import (
    DEFAULT_TENANT_ID,
    ComparisonMarkerRow,
    ComparisonResultRow,
    ComparisonRow,
    RecordingRow,
    TenantRow,
)
from services.errors import InvalidCursor, InvalidOptions, InvalidSort, RecordingNotFound
from services.indicators import compare
from services.options import parse_options, validate_options
from services.recordings import RecordingMeta, store_upload
from services.results.curves import curves_key
from services.storage import BlobNotFound, LocalBlobStore
from tests.reading import SAMPLE01, WALKING, upload_of

REFERENCE = f"{WALKING}/Walking_Hybrid_1_3.c3d"
CANDIDATE = f"{WALKING}/Walking_Hybrid_1_4.c3d"
UNRELATED = f"{SAMPLE01}/Eb015pi.c3d"  # shares no marker label with the walking trials

Store = Callable[..., RecordingRow]  # (corpus-relative path, subject=None) -> its row


@pytest.fixture
def store(
    session: Session, blobs: LocalBlobStore, sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> Store:
    def store(relative: str, subject: str | None = None) -> RecordingRow:
        upload = upload_of(corpus / relative, tmp_path / "uploads")
        row, _ = store_upload(
            session=session,
            blobs=blobs,
            sandbox=sandbox,
            tenant_id=DEFAULT_TENANT_ID,
            upload=upload,
            filename=None,
            meta=RecordingMeta(subject=subject),
        )
        return row

    return store


def _create(
    session: Session,
    reference: RecordingRow | uuid.UUID,
    candidate: RecordingRow | uuid.UUID,
    options: dict[str, object] | None = None,
) -> ComparisonRow:
    return create_comparison(
        session=session,
        tenant_id=DEFAULT_TENANT_ID,
        reference_id=reference if isinstance(reference, uuid.UUID) else reference.id,
        candidate_id=candidate if isinstance(candidate, uuid.UUID) else candidate.id,
        options=options,
        callback_url=None,
    )


def _run(
    session_factory: sessionmaker[Session], blobs: LocalBlobStore, comparison: ComparisonRow
) -> str:
    outcome = run_comparison(
        session_factory=session_factory, blobs=blobs, comparison_id=comparison.id
    )
    return outcome.status


def _results(session: Session, comparison: ComparisonRow) -> list[ComparisonResultRow]:
    query = select(ComparisonResultRow).where(ComparisonResultRow.comparison_id == comparison.id)
    return list(session.scalars(query))


def _markers(session: Session, result: ComparisonResultRow) -> list[tuple[object, ...]]:
    query = (
        select(ComparisonMarkerRow.position, ComparisonMarkerRow.label, ComparisonMarkerRow.pearson)
        .where(ComparisonMarkerRow.result_id == result.id)
        .order_by(ComparisonMarkerRow.position)
    )
    return [tuple(row) for row in session.execute(query)]


def _digits12(value: float | None) -> float | None:
    return None if value is None else float(f"{value:.12g}")


def test_a_run_stores_what_compare_finds_on_the_same_files(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    sandbox: ReaderSandbox,
    store: Store,
    corpus: Path,
) -> None:
    comparison = _create(session, store(REFERENCE), store(CANDIDATE))
    assert comparison.status == "queued" and comparison.options == validate_options({})

    assert _run(session_factory, blobs, comparison) == "succeeded"

    session.refresh(comparison)
    reference = read_c3d(corpus / REFERENCE, sandbox=sandbox)
    candidate = read_c3d(corpus / CANDIDATE, sandbox=sandbox)
    expected = compare(reference, candidate)
    assert comparison.status == "succeeded" and comparison.attempts == 1
    assert comparison.algorithm_version == ALGORITHM_VERSION
    # The stored numbers are the paper's to 12 significant digits, as the result holds them.
    assert (comparison.pearson, comparison.mse, comparison.rmse, comparison.coverage) == (
        _digits12(expected.pearson),
        _digits12(expected.mse_mm2),
        _digits12(expected.rmse_mm),
        _digits12(expected.coverage),
    )
    assert (comparison.frames_compared, comparison.markers_compared) == (
        expected.frames_compared,
        expected.markers_compared,
    )
    assert comparison.started_at is not None and comparison.finished_at is not None
    assert comparison.error_code is None

    result = get_current_result(
        session=session, tenant_id=DEFAULT_TENANT_ID, comparison_id=comparison.id
    )
    assert result is not None
    analysed = analyse(reference, candidate, parse_options({}))
    assert result.result == analysed.to_dict()
    assert result.result["algorithm_version"] == ALGORITHM_VERSION
    assert result.pearson == _digits12(expected.pearson)
    assert result.mse == _digits12(expected.mse_mm2)
    assert result.ezc3d_version == "1.7.2" and result.numpy_version
    assert result.duration_ms > 0
    markers = _markers(session, result)
    assert len(markers) == expected.markers_compared == 25
    assert markers == [
        (position, marker.label, _digits12(marker.pearson))
        for position, marker in enumerate(expected.per_marker)
    ]


def test_running_twice_leaves_one_result_and_writes_nothing_the_second_time(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    store: Store,
) -> None:
    comparison = _create(session, store(REFERENCE), store(CANDIDATE))
    assert _run(session_factory, blobs, comparison) == "succeeded"
    session.refresh(comparison)
    finished = comparison.finished_at
    [result] = _results(session, comparison)
    result_id, computed_at = result.id, result.computed_at
    markers = _markers(session, result)

    assert _run(session_factory, blobs, comparison) == "succeeded"

    session.expire_all()
    assert comparison.attempts == 1 and comparison.finished_at == finished
    [again] = _results(session, comparison)
    assert again.id == result_id and again.computed_at == computed_at
    assert _markers(session, again) == markers


def test_a_rerun_after_a_crash_overwrites_the_result_and_its_markers(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    store: Store,
) -> None:
    comparison = _create(session, store(REFERENCE), store(CANDIDATE))
    assert _run(session_factory, blobs, comparison) == "succeeded"
    [result] = _results(session, comparison)
    result_id, computed_at = result.id, result.computed_at
    markers = _markers(session, result)
    # As if a second delivery claimed it while the first was still computing.
    session.execute(
        update(ComparisonRow).where(ComparisonRow.id == comparison.id).values(status="running")
    )
    session.flush()

    assert _run(session_factory, blobs, comparison) == "succeeded"

    session.expire_all()
    assert comparison.status == "succeeded" and comparison.attempts == 2
    [again] = _results(session, comparison)
    assert again.id == result_id and again.computed_at > computed_at
    assert _markers(session, again) == markers
    count = select(func.count()).where(ComparisonMarkerRow.result_id == result_id)
    assert session.scalar(count) == 25


def test_a_comparison_left_running_by_a_dead_worker_runs_again(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    store: Store,
) -> None:
    comparison = _create(session, store(REFERENCE), store(CANDIDATE))
    comparison.status, comparison.attempts = "running", 1
    session.flush()

    assert _run(session_factory, blobs, comparison) == "succeeded"

    session.refresh(comparison)
    assert comparison.attempts == 2 and len(_results(session, comparison)) == 1


def test_nothing_to_compare_fails_with_its_code_and_message(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    store: Store,
) -> None:
    comparison = _create(session, store(REFERENCE), store(UNRELATED))

    assert _run(session_factory, blobs, comparison) == "failed"

    session.refresh(comparison)
    assert comparison.status == "failed" and comparison.error_code == "no_common_markers"
    assert comparison.error_message and "share no marker label" in comparison.error_message
    assert comparison.pearson is None and _results(session, comparison) == []
    assert _run(session_factory, blobs, comparison) == "failed"


def test_an_internal_error_fails_the_comparison_and_is_raised(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    store: Store,
    caplog: pytest.LogCaptureFixture,
) -> None:
    reference = store(REFERENCE)
    comparison = _create(session, reference, store(CANDIDATE))
    blobs.delete(reference.arrays_key)

    with caplog.at_level(logging.ERROR), pytest.raises(BlobNotFound):
        _run(session_factory, blobs, comparison)

    session.refresh(comparison)
    assert comparison.status == "failed" and comparison.error_code == INTERNAL_ERROR
    assert any(record.exc_info for record in caplog.records)


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"method": "dtw"}, "method"),
        ({"schema_version": 3}, "schema_version"),
        ({"cycles": {"mode": "wavelet"}}, "cycles.mode"),
        ({"window": 3}, "window"),
    ],
)
def test_invalid_options_name_the_bad_field(
    session: Session,
    store: Store,
    options: dict[str, object],
    field: str,
) -> None:
    recording = store(REFERENCE)
    with pytest.raises(InvalidOptions) as raised:
        _create(session, recording, recording, options=options)
    assert [error.field for error in raised.value.errors] == [field]
    assert field in raised.value.message


def test_a_recording_of_another_tenant_is_not_found(
    session: Session,
    store: Store,
) -> None:
    mine = store(REFERENCE)
    other = TenantRow(name="other")
    session.add(other)
    session.flush()
    with pytest.raises(RecordingNotFound):
        create_comparison(
            session=session,
            tenant_id=other.id,
            reference_id=mine.id,
            candidate_id=mine.id,
            options=None,
            callback_url=None,
        )
    with pytest.raises(RecordingNotFound):
        _create(session, mine, uuid.uuid4())
    comparison = _create(session, mine, mine)
    assert get_comparison(session=session, tenant_id=other.id, comparison_id=comparison.id) is None


def _page_through(
    session: Session, sort: str, limit: int = 2, **filters: object
) -> list[uuid.UUID]:
    ids: list[uuid.UUID] = []
    cursor: str | None = None
    while True:
        page = list_comparisons(
            session=session,
            tenant_id=DEFAULT_TENANT_ID,
            sort=sort,
            cursor=cursor,
            limit=limit,
            **filters,  # type: ignore[arg-type]
        )
        ids += [row.id for row in page.items]
        if page.next_cursor is None:
            return ids
        cursor = page.next_cursor


def test_listing_sorts_by_any_indicator_with_missing_values_last(
    session: Session,
    store: Store,
) -> None:
    a, b = store(REFERENCE, subject="S1"), store(CANDIDATE, subject="S2")
    c = store(UNRELATED, subject="S3")
    pairs = [(a, b), (b, a), (a, a), (b, c), (c, c), (a, c)]
    pearsons = [0.5, None, 0.9, 0.5, -0.2, None]
    mses = [4.0, 1.0, 2.0, 3.0, 5.0, None]
    rows = [_create(session, ref, cand) for ref, cand in pairs]
    for row, pearson, mse in zip(rows, pearsons, mses, strict=True):
        row.pearson, row.mse = pearson, mse
        row.status = "succeeded" if pearson is not None else "failed"
    session.flush()

    def order(values: list[float | None], descending: bool) -> list[uuid.UUID]:
        present = [(v, r.id) for v, r in zip(values, rows, strict=True) if v is not None]
        absent = [r.id for v, r in zip(values, rows, strict=True) if v is None]
        return [i for _, i in sorted(present, reverse=descending)] + sorted(
            absent, reverse=descending
        )

    assert _page_through(session, "pearson") == order(pearsons, descending=False)
    assert _page_through(session, "-pearson") == order(pearsons, descending=True)
    assert _page_through(session, "mse", limit=1) == order(mses, descending=False)
    assert _page_through(session, "-mse", limit=4) == order(mses, descending=True)
    assert _page_through(session, "-created_at") == [r.id for r in reversed(rows)]
    assert _page_through(session, "created_at", limit=5) == [r.id for r in rows]
    assert _page_through(session, "coverage") == sorted(r.id for r in rows)

    assert set(_page_through(session, "-created_at", recording_id=c.id)) == {
        rows[3].id,
        rows[4].id,
        rows[5].id,
    }
    assert set(_page_through(session, "pearson", subject="S2")) == {
        rows[0].id,
        rows[1].id,
        rows[3].id,
    }
    assert _page_through(session, "pearson", subject="S1", status="failed") == sorted(
        [rows[1].id, rows[5].id]
    )

    with pytest.raises(InvalidSort):
        list_comparisons(session=session, tenant_id=DEFAULT_TENANT_ID, sort="label")
    first = list_comparisons(session=session, tenant_id=DEFAULT_TENANT_ID, sort="mse", limit=1)
    with pytest.raises(InvalidCursor):
        list_comparisons(
            session=session, tenant_id=DEFAULT_TENANT_ID, sort="-mse", cursor=first.next_cursor
        )


def test_a_cycles_run_stores_its_mean_cycles_beside_the_result_and_a_default_run_none(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    store: Store,
) -> None:
    reference, candidate = store(REFERENCE), store(CANDIDATE)
    cycles = _create(session, reference, candidate, {"cycles": {"mode": "auto"}})
    plain = _create(session, reference, candidate)
    assert (
        _run(session_factory, blobs, cycles) == _run(session_factory, blobs, plain) == "succeeded"
    )

    found = get_curves(
        session=session, blobs=blobs, tenant_id=DEFAULT_TENANT_ID, comparison_id=cycles.id
    )
    stored = get_current_result(
        session=session, tenant_id=DEFAULT_TENANT_ID, comparison_id=cycles.id
    )
    assert found is not None and stored is not None
    curves = {
        "mean_cycle": True,
        "dtw_path": False,
        "rowing_strokes": False,
        "spm_statistic": False,
    }
    assert stored.result["curves"] == curves
    assert blobs.exists(curves_key(cycles.id, ALGORITHM_VERSION))
    assert list(found.labels) == [m["label"] for m in stored.result["per_marker"]]
    assert found.mean_cycle_reference is not None
    assert found.mean_cycle_reference.shape == (101, len(found.labels), 3)
    assert "mean_cycle" not in stored.result["cycles"]  # not in the result itself

    assert (
        get_curves(
            session=session, blobs=blobs, tenant_id=DEFAULT_TENANT_ID, comparison_id=plain.id
        )
        is None
    )
    assert not blobs.exists(curves_key(plain.id, ALGORITHM_VERSION))
