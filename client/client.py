"""``C3DSimClient``: the service's API for a lab's own scripts, on httpx, typed.

Every request is retried on what is worth retrying (connection failures,
timeouts, 429, 502, 503, 504), with exponential backoff and full jitter and at
least the server's ``Retry-After``. The POSTs are safe to retry because each
call sends an ``Idempotency-Key`` (the caller's or a new UUID) that stays the
same across its retries: the API answers a repeat with the first answer, or
409 ``idempotency_key_in_use`` while the first is still running, which is
retried too. Uploads are idempotent anyway (the same bytes answer 200 with the
stored recording); the key makes a retried upload answer exactly as the first.
"""

from __future__ import annotations

import json
import logging
import re
import time
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self

import httpx

from client.errors import ApiError, ComparisonFailed, ComparisonNotFinished, WaitTimeout
from client.errors import TransportError as ClientTransportError
from client.models import Comparison, ComparisonResult, Recording, Upload
from client.retry import RETRIED_TRANSPORT_ERRORS, Backoff

log = logging.getLogger("c3dsim.client")

IDEMPOTENCY_HEADER: Final = "Idempotency-Key"
REPLAYED_HEADER: Final = "Idempotent-Replayed"
# The fields POST /v1/recordings takes besides the file; anything else a
# caller passes goes into the free-form ``metadata`` JSON object.
FORM_FIELDS: Final = frozenset({"subject", "session", "trial", "tags"})
MAX_WAIT_S: Final = 30.0  # the API's bound on Prefer: wait
_SHA256: Final = re.compile(r"^[0-9a-fA-F]{64}$")
_PAGE_SIZE: Final = 200
_MIN_POLL_S: Final = 1.0

RetryHook = Callable[[int, float, str], None]
"""Called before each retry with the attempt number (1-based), the delay and the reason."""


class C3DSimClient:
    """A client of one c3dsim service, as one tenant (the key's).

    ``timeout`` bounds each request (seconds, connecting and each read);
    ``retries`` is how many times a failed request is sent again.
    Thread-safe: an ingest shares one client between its threads.
    Use it as a context manager, or call ``close()``.
    """

    def __init__(
        self,
        base_url: str,
        api_key: str,
        *,
        timeout: float = 60.0,
        retries: int = 4,
        backoff: Backoff | None = None,
        on_retry: RetryHook | None = None,
        max_connections: int = 16,
    ) -> None:
        if retries < 0:
            raise ValueError("retries must be >= 0")
        self._timeout = timeout
        self._retries = retries
        self._backoff = backoff or Backoff()
        self._on_retry = on_retry
        self._http = httpx.Client(
            base_url=base_url.rstrip("/"),
            timeout=timeout,
            headers={"Authorization": f"Bearer {api_key}", "User-Agent": "c3dsim-client/1"},
            limits=httpx.Limits(max_connections=max_connections),
            # The API answers with its resources, not redirects; one would only
            # carry the key somewhere else.
            follow_redirects=False,
        )

    @property
    def base_url(self) -> str:
        return str(self._http.base_url)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    # Recordings

    def upload(
        self,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        *,
        filename: str | None = None,
        idempotency_key: str | None = None,
    ) -> Upload:
        """Upload one C3D file; the recording, and whether this call stored it.

        ``metadata`` keys ``subject``, ``session``, ``trial`` and ``tags`` (a
        list or a comma-separated string) become those fields of the
        recording; ``metadata`` (a dict) and every other key go into its
        free-form ``metadata`` object. ``filename`` defaults to the file's
        name. Raises ``ApiError`` (422 with the reader's ``code``, e.g.
        ``not_c3d`` or ``truncated``, for a file it cannot read; 413 past the
        size limit).
        """
        path = Path(path)
        data = _form_fields(metadata or {})
        key = idempotency_key or str(uuid.uuid4())

        def send() -> httpx.Response:
            # Opened per attempt: a retry sends the file from its first byte.
            with open(path, "rb") as handle:
                return self._http.post(
                    "/v1/recordings",
                    files={"file": (filename or path.name, handle, "application/octet-stream")},
                    data=data,
                    headers={IDEMPOTENCY_HEADER: key},
                )

        response = self._send(send)
        return Upload(
            recording=Recording.model_validate(response.json()),
            created=response.status_code == 201,
            replayed=response.headers.get(REPLAYED_HEADER, "").lower() == "true",
        )

    def upload_recording(
        self,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        *,
        filename: str | None = None,
        idempotency_key: str | None = None,
    ) -> Recording:
        """``upload(...)``'s recording: the stored one, new or not."""
        return self.upload(
            path, metadata, filename=filename, idempotency_key=idempotency_key
        ).recording

    def find_recording_by_sha256(self, sha256: str) -> Recording | None:
        """The tenant's recording of the file with this SHA-256 (hex), or None."""
        if not _SHA256.match(sha256):
            raise ValueError(f"not a hex SHA-256: {sha256!r}")
        page = self._get_json("/v1/recordings", params={"sha256": sha256.lower(), "limit": 1})
        items = page.get("items") or []
        return Recording.model_validate(items[0]) if items else None

    def get_recording(self, recording_id: uuid.UUID | str) -> Recording:
        return Recording.model_validate(self._get_json(f"/v1/recordings/{recording_id}"))

    def list_recordings(
        self,
        *,
        subject: str | None = None,
        session: str | None = None,
        tag: str | None = None,
        sha256: str | None = None,
        page_size: int = _PAGE_SIZE,
    ) -> Iterator[Recording]:
        """Every recording matching all the filters given, newest first, page by page."""
        filters = {"subject": subject, "session": session, "tag": tag, "sha256": sha256}
        for item in self._pages("/v1/recordings", filters, page_size):
            yield Recording.model_validate(item)

    def download_recording(self, recording_id: uuid.UUID | str, destination: str | Path) -> Path:
        """Write the recording's original bytes to ``destination``; the path.

        Written to a temp file beside it first and renamed once whole, so a
        failed download leaves no partial file under the name.
        """
        destination = Path(destination)
        partial = destination.with_name(f".{destination.name}.part")

        def send() -> httpx.Response:
            with (
                self._http.stream("GET", f"/v1/recordings/{recording_id}/file") as response,
                open(partial, "wb") as out,
            ):
                if response.is_success:
                    for chunk in response.iter_bytes():
                        out.write(chunk)
                else:
                    response.read()  # the problem's body, for ApiError
                return response

        try:
            self._send(send)
            partial.replace(destination)
        finally:
            partial.unlink(missing_ok=True)
        return destination

    # Comparisons

    def create_comparison(
        self,
        reference_id: uuid.UUID | str,
        candidate_id: uuid.UUID | str,
        options: Mapping[str, Any] | None = None,
        *,
        callback_url: str | None = None,
        idempotency_key: str | None = None,
    ) -> Comparison:
        """Ask for a comparison of two stored recordings; it is queued (202)."""
        body: dict[str, Any] = {
            "reference_id": str(reference_id),
            "candidate_id": str(candidate_id),
        }
        if options is not None:
            body["options"] = dict(options)
        if callback_url is not None:
            body["callback_url"] = callback_url
        headers = {IDEMPOTENCY_HEADER: idempotency_key or str(uuid.uuid4())}
        response = self._send(
            lambda: self._http.post("/v1/comparisons", json=body, headers=headers)
        )
        return Comparison.model_validate(response.json())

    def get_comparison(self, comparison_id: uuid.UUID | str, *, wait_s: float = 0.0) -> Comparison:
        """The comparison now, or (``wait_s`` > 0, up to 30) once it ends or ``wait_s`` passed."""
        headers = {}
        timeout = self._timeout
        if wait_s > 0:
            headers["Prefer"] = f"wait={wait_s:g}"
            # The server holds the answer for up to wait_s: the read must outlast it.
            timeout += wait_s
        response = self._send(
            lambda: self._http.get(
                f"/v1/comparisons/{comparison_id}", headers=headers, timeout=timeout
            )
        )
        return Comparison.model_validate(response.json())

    def wait_for_comparison(
        self,
        comparison_id: uuid.UUID | str,
        *,
        timeout_s: float = 300.0,
        poll_s: float = 10.0,
        on_progress: Callable[[Comparison], None] | None = None,
    ) -> Comparison:
        """The comparison once it has succeeded or failed (check ``status``).

        Each request asks the server to hold the answer until the end
        (``Prefer: wait``, up to ``poll_s`` seconds), so a wait costs a request
        every ``poll_s`` seconds, not a busy poll. ``on_progress`` is called
        with every answer. Raises ``WaitTimeout`` after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            remaining = deadline - time.monotonic()
            wait_s = max(0.0, min(poll_s, remaining, MAX_WAIT_S))
            asked = time.monotonic()
            comparison = self.get_comparison(comparison_id, wait_s=wait_s)
            if on_progress is not None:
                on_progress(comparison)
            if comparison.finished:
                return comparison
            if time.monotonic() >= deadline:
                raise WaitTimeout(str(comparison_id), comparison.status, timeout_s)
            # Unfinished but answered well before the wait asked for: a server
            # (or proxy) that ignores Prefer. Poll at a modest pace, not in a spin.
            early_by = min(wait_s, _MIN_POLL_S) - (time.monotonic() - asked)
            if early_by > 0:
                time.sleep(max(0.0, min(early_by, deadline - time.monotonic())))

    def get_result(self, comparison_id: uuid.UUID | str) -> ComparisonResult:
        """The result of a comparison that has succeeded.

        Raises ``ComparisonFailed`` for one that failed and
        ``ComparisonNotFinished`` for one still queued or running.
        """
        comparison = self.get_comparison(comparison_id)
        if comparison.status == "failed":
            error = comparison.error
            raise ComparisonFailed(
                str(comparison_id),
                error.code if error else "unknown",
                error.message if error else "",
            )
        result = comparison.parsed_result()
        if result is None:
            raise ComparisonNotFinished(str(comparison_id), comparison.status)
        return result

    def list_comparisons(
        self,
        *,
        recording_id: uuid.UUID | str | None = None,
        subject: str | None = None,
        status: str | None = None,
        sort: str | None = None,
        page_size: int = _PAGE_SIZE,
    ) -> Iterator[Comparison]:
        """Every comparison matching the filters (summaries: no ``result``), page by page."""
        filters = {
            "recording_id": None if recording_id is None else str(recording_id),
            "subject": subject,
            "status": status,
            "sort": sort,
        }
        for item in self._pages("/v1/comparisons", filters, page_size):
            yield Comparison.model_validate(item)

    # Plumbing

    def _pages(
        self, path: str, filters: Mapping[str, str | None], page_size: int
    ) -> Iterator[dict[str, Any]]:
        params: dict[str, Any] = {k: v for k, v in filters.items() if v is not None}
        params["limit"] = page_size
        while True:
            page = self._get_json(path, params=params)
            yield from page.get("items") or []
            cursor = page.get("next_cursor")
            if not cursor:
                return
            params["cursor"] = cursor

    def _get_json(self, path: str, *, params: Mapping[str, Any] | None = None) -> dict[str, Any]:
        response = self._send(lambda: self._http.get(path, params=params))
        body = response.json()
        if not isinstance(body, dict):
            raise ApiError(
                response.status_code, "unexpected_body", "Unexpected answer", "not a JSON object"
            )
        return body

    def _send(self, send: Callable[[], httpx.Response]) -> httpx.Response:
        """``send()`` until it succeeds, fails for good, or the retries run out."""
        attempt = 0
        while True:
            try:
                response = send()
            except RETRIED_TRANSPORT_ERRORS as exc:
                if attempt >= self._retries:
                    raise ClientTransportError(
                        f"{self.base_url}: {type(exc).__name__}: {exc or 'no answer'}"
                    ) from exc
                reason = f"{type(exc).__name__}: {exc}"
                delay = self._backoff.delay_s(attempt)
            else:
                if response.is_success:
                    return response
                error = ApiError.from_response(response)
                if not error.transient or attempt >= self._retries:
                    raise error
                reason = str(error)
                delay = self._backoff.delay_s(attempt, retry_after_s=error.retry_after_s)
            attempt += 1
            log.info("retry %d in %.2f s: %s", attempt, delay, reason)
            if self._on_retry is not None:
                self._on_retry(attempt, delay, reason)
            time.sleep(delay)


def _form_fields(metadata: Mapping[str, Any]) -> dict[str, Any]:
    """The upload form's text fields for ``metadata`` (see ``C3DSimClient.upload``)."""

    data: dict[str, Any] = {}
    free: dict[str, Any] = {}
    for name, value in metadata.items():
        if value is None:
            continue
        if name == "tags":
            tags = [value] if isinstance(value, str) else [str(tag) for tag in value]
            if tags:
                data["tags"] = tags
        elif name in FORM_FIELDS:
            data[name] = str(value)
        elif name == "metadata":
            if not isinstance(value, Mapping):
                raise TypeError("metadata['metadata'] must be a mapping")
            free.update(value)
        else:
            free[name] = value
    if free:
        data["metadata"] = json.dumps(free, allow_nan=False)
    return data
