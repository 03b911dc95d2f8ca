"""multipart/form-data read part by part as the body arrives, nothing spooled.

FastAPI's ``UploadFile`` lets Starlette parse the whole body first, spooling
files to memory (then disk) before the endpoint runs: a size limit checked
afterwards comes too late. Here python-multipart's push parser is fed
``request.stream()`` chunk by chunk, and a file part is handed on as an async
iterator of its bytes, so whoever consumes it (``receive_upload``) sees the
data as it arrives and can stop at the limit, with or without Content-Length.

Text fields are small by contract and read whole, up to ``max_field_bytes``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import AsyncIterator
from dataclasses import dataclass, field
from typing import Final

from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from api.limits import BodyTooLarge

MAX_FIELD_BYTES: Final = 64 * 1024
MAX_PARTS: Final = 32
_MAX_PART_HEADERS: Final = 16
_MAX_HEADER_BYTES: Final = 8 * 1024
# After a rejected upload, read (and discard) this much of the rest of the body
# before answering: a client that writes its whole body before reading the
# response (most do) would otherwise see a reset connection, not the 413.
DRAIN_LIMIT_BYTES: Final = 16 * 2**20


class MalformedForm(ValueError):
    """The body is not well-formed multipart/form-data (or breaks its limits)."""


class NotMultipart(MalformedForm):
    """The body is not multipart/form-data at all."""


class FieldTooLarge(MalformedForm):
    def __init__(self, name: str, limit: int) -> None:
        super().__init__(f"form field '{name}' is longer than {limit} bytes")
        self.name = name


@dataclass(slots=True)
class _Events:
    """What the parser's callbacks saw, waiting to be consumed in order."""

    queue: deque[tuple[str, bytes]] = field(default_factory=deque)
    header_name: bytearray = field(default_factory=bytearray)
    header_value: bytearray = field(default_factory=bytearray)
    finished: bool = False


@dataclass(slots=True)
class FormPart:
    """One part of the form. ``chunks()`` yields its bytes; read it before the next part."""

    name: str
    filename: str | None
    content_type: str | None
    _form: StreamingForm = field(repr=False)
    _consumed: bool = field(default=False, repr=False)

    async def chunks(self) -> AsyncIterator[bytes]:
        if self._consumed:
            raise RuntimeError(f"form part '{self.name}' was read already")
        self._consumed = True
        while (event := await self._form._next_event()) is not None:
            kind, data = event
            if kind == "data":
                yield data
            elif kind == "end":
                return
            else:  # pragma: no cover - the parser guarantees the order
                raise MalformedForm(f"unexpected {kind} inside form part '{self.name}'")
        raise MalformedForm(f"the body ended inside form part '{self.name}'")

    async def read_text(self, limit: int = MAX_FIELD_BYTES) -> str:
        buffer = bytearray()
        async for chunk in self.chunks():
            buffer += chunk
            if len(buffer) > limit:
                raise FieldTooLarge(self.name, limit)
        try:
            return buffer.decode("utf-8")
        except UnicodeDecodeError:
            raise MalformedForm(f"form field '{self.name}' is not UTF-8 text") from None

    async def skip(self) -> None:
        if not self._consumed:
            async for _ in self.chunks():
                pass


class StreamingForm:
    """Iterate ``async for part in StreamingForm(request).parts()``."""

    def __init__(self, request: Request, *, max_parts: int = MAX_PARTS) -> None:
        content_type, options = parse_options_header(request.headers.get("content-type"))
        if content_type != b"multipart/form-data":
            raise NotMultipart("expected a multipart/form-data body")
        boundary = options.get(b"boundary")
        if not boundary:
            raise MalformedForm("the multipart/form-data body has no boundary")
        self._request = request
        self._max_parts = max_parts
        self._state = _Events()
        self._stream: AsyncIterator[bytes] | None = None
        self._drained = False
        state = self._state

        def on_header_field(data: bytes, start: int, end: int) -> None:
            state.header_name += data[start:end]

        def on_header_value(data: bytes, start: int, end: int) -> None:
            state.header_value += data[start:end]

        def on_header_end() -> None:
            name = bytes(state.header_name).strip().lower()
            state.queue.append(("header", name + b":" + bytes(state.header_value).strip()))
            state.header_name.clear()
            state.header_value.clear()

        def on_part_data(data: bytes, start: int, end: int) -> None:
            state.queue.append(("data", data[start:end]))

        def on_end() -> None:
            state.finished = True

        try:
            self._parser = MultipartParser(
                boundary,
                callbacks={
                    "on_part_begin": lambda: state.queue.append(("begin", b"")),
                    "on_header_field": on_header_field,
                    "on_header_value": on_header_value,
                    "on_header_end": on_header_end,
                    "on_headers_finished": lambda: state.queue.append(("headers", b"")),
                    "on_part_data": on_part_data,
                    "on_part_end": lambda: state.queue.append(("end", b"")),
                    "on_end": on_end,
                },
                max_header_count=_MAX_PART_HEADERS,
                max_header_size=_MAX_HEADER_BYTES,
            )
        except FormParserError as exc:
            raise MalformedForm(str(exc)) from None

    async def _next_event(self) -> tuple[str, bytes] | None:
        """The parser's next event, pulling more of the body only when none is waiting."""
        queue = self._state.queue
        while not queue:
            if self._stream is None:
                self._stream = self._request.stream()
            try:
                chunk = await anext(self._stream)
            except StopAsyncIteration:
                return None
            except ClientDisconnect:
                raise MalformedForm("the client disconnected before the body ended") from None
            try:
                self._parser.write(chunk)
            except FormParserError as exc:
                raise MalformedForm(f"malformed multipart body: {exc}") from None
        return queue.popleft()

    async def parts(self) -> AsyncIterator[FormPart]:
        count = 0
        headers: dict[bytes, bytes] = {}
        while (event := await self._next_event()) is not None:
            kind, data = event
            if kind == "begin":
                headers = {}
            elif kind == "header":
                name, _, value = data.partition(b":")
                headers[name] = value
            elif kind == "headers":
                count += 1
                if count > self._max_parts:
                    raise MalformedForm(f"the form has more than {self._max_parts} parts")
                part = _part(self, headers)
                yield part
                # The consumer may have left the part unread; its bytes are
                # still between us and the next part.
                await part.skip()
            else:  # pragma: no cover - chunks() consumes data and end
                raise MalformedForm(f"unexpected {kind} between form parts")
        if not self._state.finished:
            raise MalformedForm("the multipart body ended before its closing boundary")

    async def drain(self, limit: int = DRAIN_LIMIT_BYTES) -> None:
        """Read and drop up to ``limit`` more bytes of the body, so the client can hear us."""
        if self._drained:
            return
        self._drained = True
        if self._stream is None:
            self._stream = self._request.stream()
        await _discard(self._stream, limit)


async def drain(request: Request, limit: int = DRAIN_LIMIT_BYTES) -> None:
    """Read and drop up to ``limit`` bytes of a body nobody will parse."""
    await _discard(request.stream(), limit)


async def _discard(stream: AsyncIterator[bytes], limit: int) -> None:
    seen = 0
    try:
        async for chunk in stream:
            seen += len(chunk)
            if seen > limit:
                return
    except (ClientDisconnect, BodyTooLarge):
        # Draining stops at the gate's limit too; the error being answered
        # is the one that made us drain, not this one.
        return


def _part(form: StreamingForm, headers: dict[bytes, bytes]) -> FormPart:
    disposition, options = parse_options_header(headers.get(b"content-disposition"))
    name = options.get(b"name")
    if disposition != b"form-data" or name is None:
        raise MalformedForm("a form part has no Content-Disposition: form-data; name=...")
    filename = options.get(b"filename")
    content_type = headers.get(b"content-type")
    return FormPart(
        name=name.decode("utf-8", errors="replace"),
        filename=None if filename is None else filename.decode("utf-8", errors="replace"),
        content_type=None if content_type is None else content_type.decode("latin-1"),
        _form=form,
    )


__all__ = [
    "DRAIN_LIMIT_BYTES",
    "FieldTooLarge",
    "FormPart",
    "MalformedForm",
    "NotMultipart",
    "StreamingForm",
    "drain",
]
