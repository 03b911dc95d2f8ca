"""The ``Idempotency-Key`` header of the POST endpoints that create something.

An endpoint takes ``IdempotencyDep`` and, once it has read and checked the
request (before any side effect), calls ``begin(parts)`` with what identifies
the request; a stored answer comes back to be returned as it is. Then
``finish(response)`` stores its answer, or ``abandon()`` frees the key when
it answers an error (so that the client may retry with the same key). Without
the header every call is a no-op.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, field
from typing import Annotated, Any, Final

from fastapi import Depends, Header, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse

from api.auth import request_owner
from api.deps import AppServices, services_of
from api.problems import Problem, field_error
from services import idempotency
from services.idempotency import IdempotencyKeyInUse, IdempotencyKeyReused, StoredResponse

HEADER: Final = "Idempotency-Key"
REPLAYED_HEADER: Final = "Idempotent-Replayed"
_MAX_KEY_LENGTH: Final = 255
# The headers a replay repeats; the rest (request id, ...) are the replay's own.
_KEPT_HEADERS: Final = ("location",)


@dataclass(slots=True)
class Idempotency:
    services: AppServices
    tenant_id: uuid.UUID
    key: str | None
    method: str
    path: str
    _claimed: bool = field(default=False)

    async def begin(self, parts: dict[str, Any]) -> JSONResponse | None:
        """The first answer for this key (to return as it is), or None to go ahead."""
        if self.key is None:
            return None
        try:
            stored = await run_in_threadpool(
                idempotency.claim,
                session_factory=self.services.session_factory,
                tenant_id=self.tenant_id,
                key=self.key,
                request_fingerprint=idempotency.fingerprint(self.method, self.path, parts),
                ttl_s=self.services.settings.idempotency_ttl_s,
            )
        except IdempotencyKeyInUse as exc:
            raise Problem(409, exc.code, exc.message, title="Request in progress") from None
        except IdempotencyKeyReused as exc:
            raise Problem(
                422, exc.code, exc.message, title="Idempotency-Key reused",
                errors=[{"field": HEADER, "in": "header", "message": exc.message}],
            ) from None  # fmt: skip
        if stored is None:
            self._claimed = True
            return None
        return JSONResponse(
            stored.body,
            status_code=stored.status_code,
            headers={**stored.headers, REPLAYED_HEADER: "true"},
        )

    async def finish(self, response: JSONResponse) -> JSONResponse:
        """Store ``response`` (a JSON answer) as the key's answer; return it."""
        if self._claimed and self.key is not None:
            stored = StoredResponse(
                status_code=response.status_code,
                body=json.loads(bytes(response.body)),
                headers={
                    name: value for name, value in response.headers.items() if name in _KEPT_HEADERS
                },
            )
            await run_in_threadpool(
                idempotency.complete,
                session_factory=self.services.session_factory,
                tenant_id=self.tenant_id,
                key=self.key,
                response=stored,
            )
            self._claimed = False
        return response

    async def abandon(self) -> None:
        """Free the key: the request ends in an error, a retry may run it again."""
        if self._claimed and self.key is not None:
            self._claimed = False
            await run_in_threadpool(
                idempotency.release,
                session_factory=self.services.session_factory,
                tenant_id=self.tenant_id,
                key=self.key,
            )


async def get_idempotency(  # async: called in the loop, not a thread (api.deps)
    request: Request,
    idempotency_key: Annotated[
        str | None,
        Header(
            alias=HEADER,
            description="a unique key per request (e.g. a UUID): a retry with the same key "
            "gets the first answer again; keys expire after 24 hours",
        ),
    ] = None,
) -> Idempotency:
    # The services and the tenant are not declared as dependencies here: FastAPI
    # solves a declared one again for each dependency that declares it (caching
    # only its value), and the endpoints declare both already (the 401 and the
    # security scheme in OpenAPI come from their ``TenantDep``).
    services = services_of(request)
    tenant_id = (await request_owner(request)).tenant_id
    key = idempotency_key
    if key is not None and not (
        0 < len(key) <= _MAX_KEY_LENGTH and key.isascii() and key.isprintable()
    ):
        raise field_error(
            HEADER, f"1 to {_MAX_KEY_LENGTH} printable ASCII characters", location="header"
        )
    return Idempotency(
        services=services,
        tenant_id=tenant_id,
        key=key,
        method=request.method,
        path=request.url.path,
    )


IdempotencyDep = Annotated[Idempotency, Depends(get_idempotency)]
