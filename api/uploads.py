"""Receiving a multipart form whose files go straight to temp files, within the limit.

Used by ``POST /v1/recordings`` (one file) and ``POST /v1/comparisons`` (two).
Files stream through ``receive_upload`` as the body arrives (hashing, counting,
stopping at the limit); text fields are kept. Whatever fails, the temp files
received so far are removed, and the rest of the body is read (up to a bound)
before the error is answered, so that a client still sending hears it.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from starlette.requests import Request

from api.forms import StreamingForm, drain
from api.problems import field_error
from services.json_text import JSONTextError, parse_json
from services.settings import Settings
from services.storage import Upload, UploadTooLarge, receive_upload

# Room for the boundaries, part headers and text fields around the files.
_FORM_OVERHEAD_BYTES: Final = 2**20
_TEXT_LIMIT: Final = 200
_NOT_STORABLE: Final = "holds a NUL character or an unpaired surrogate, which cannot be stored"


@dataclass(slots=True)
class ReceivedFile:
    upload: Upload
    filename: str | None


@dataclass(slots=True)
class ReceivedForm:
    files: dict[str, ReceivedFile] = field(default_factory=dict)
    fields: dict[str, list[str]] = field(default_factory=dict)

    def discard(self) -> None:
        """Remove every temp file (storing copies what it keeps)."""
        for received in self.files.values():
            received.upload.discard()

    def _single(self, name: str) -> str:
        values = self.fields.get(name, [])
        if len(values) > 1:
            raise field_error(name, "given more than once")
        return values[0] if values else ""

    def text(self, name: str) -> str | None:
        """A single-valued text field, stripped; None when absent or blank."""
        value = self._single(name).strip()
        if len(value) > _TEXT_LIMIT:
            raise field_error(name, f"longer than {_TEXT_LIMIT} characters")
        return value or None

    def tags(self, name: str = "tags") -> list[str]:
        """Tags given comma-separated, repeated, or both; in order, without repeats."""
        tags: dict[str, None] = {}
        for value in self.fields.get(name, []):
            for tag in value.split(","):
                tag = tag.strip()
                if len(tag) > _TEXT_LIMIT:
                    raise field_error(name, f"a tag is longer than {_TEXT_LIMIT} characters")
                if tag:
                    tags[tag] = None
        return list(tags)

    def json_object(self, name: str) -> dict[str, Any] | None:
        text = self._single(name)
        if not text.strip():
            return None
        try:
            # Bounded: nesting measured before parsing, numbers finite (services.json_text).
            value = parse_json(text)
        except JSONTextError as exc:
            raise field_error(name, str(exc)) from None
        if not isinstance(value, dict):
            raise field_error(name, "must be a JSON object")
        if not _storable(value):
            raise field_error(name, _NOT_STORABLE)
        return value


def _storable(value: Any) -> bool:
    """Whether PostgreSQL can store every string in ``value``: no NUL, no lone surrogate.

    JSON's ``\\u0000`` and ``\\ud800`` escapes parse fine in Python, and JSONB refuses both.
    """
    if isinstance(value, str):
        if "\x00" in value:
            return False
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return False
        return True
    if isinstance(value, dict):
        return all(_storable(k) and _storable(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_storable(v) for v in value)
    return True


def upload_tmp_dir(settings: Settings) -> Path:
    # Beside the blobs, on the same file system, so storing can be a quick copy.
    return settings.data_dir / "tmp"


async def receive_form(
    request: Request,
    *,
    settings: Settings,
    file_fields: Collection[str],
    text_fields: Collection[str],
) -> ReceivedForm:
    """Read the whole form; files into temp files the caller must ``discard``."""
    limit = settings.upload_limit_bytes
    declared = request.headers.get("content-length")
    if (
        declared is not None
        and declared.isdigit()
        and int(declared) > limit * len(file_fields) + _FORM_OVERHEAD_BYTES
    ):
        # Too large by its own account. A client that sent Expect: 100-continue
        # (curl does for large bodies) waits for us before sending the body:
        # answer now and it never sends it. Any other is already sending;
        # read a bounded part, so that it is still listening when we answer.
        if "100-continue" not in request.headers.get("expect", "").lower():
            await drain(request)
        raise UploadTooLarge(limit)
    form = StreamingForm(request)
    received = ReceivedForm()
    try:
        async for part in form.parts():
            if part.name in file_fields:
                if part.name in received.files:
                    raise field_error(part.name, "given more than once")
                upload = await receive_upload(
                    part.chunks(), tmp_dir=upload_tmp_dir(settings), limit_bytes=limit
                )
                # The client's name is metadata only; PostgreSQL text holds no NUL.
                filename = None if part.filename is None else part.filename.replace("\x00", "")
                received.files[part.name] = ReceivedFile(upload, filename)
            elif part.name in text_fields:
                value = await part.read_text()
                if "\x00" in value:
                    raise field_error(part.name, _NOT_STORABLE)
                received.fields.setdefault(part.name, []).append(value)
            else:
                expected = ", ".join(sorted([*file_fields, *text_fields]))
                raise field_error(part.name, f"unknown form field (expected: {expected})")
        for name in file_fields:
            if name not in received.files:
                raise field_error(name, "a file is required")
    except Exception:
        received.discard()
        await form.drain()
        raise
    except BaseException:  # cancelled: no time to drain
        received.discard()
        raise
    return received
