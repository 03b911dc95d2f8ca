"""``POST /v1/erasures``: erase a subject (a person) from the tenant's data.

A POST with the name in the body rather than ``DELETE /v1/subjects/{name}``:
request paths are written to the access log, and a name is personal data.
"""

from __future__ import annotations

import logging
from typing import Any, Final

from fastapi import APIRouter
from psycopg.errors import DeadlockDetected, SerializationFailure
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.exc import OperationalError

from api.deps import ServicesDep, TenantDep
from api.problems import MEDIA_TYPE
from services.erasure import delete_unreferenced, erase_subject
from services.text import StoredStr

router = APIRouter(prefix="/v1/erasures", tags=["erasure"])
log = logging.getLogger("c3dsim.api.erasure")

_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}
# An erasure rewrites rows all over the tenant's data, so a worker writing a
# result or the sweeper requeueing may deadlock with it; PostgreSQL then aborts
# one side, and the erasure (all of it in one transaction) is simply run again.
_ATTEMPTS: Final = 4


class ErasureRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    subject: StoredStr = Field(min_length=1, max_length=200, description="the subject's name")


class ErasureOut(BaseModel):
    recordings_deleted: int
    blobs_deleted: int


@router.post(
    "",
    response_model=ErasureOut,
    summary="Erase a subject: every recording of theirs and their name wherever it is stored",
    description="Deletes each of the tenant's recordings with this `subject` (as `DELETE "
    "/v1/recordings/{id}` would: originals and arrays go unless another recording shares "
    "them; comparisons keep their numbers) and removes the name from the tags and metadata "
    "of the tenant's other recordings. Erasing a name that is stored nowhere is not an error.",
    responses={422: _PROBLEM},
)
def erase(body: ErasureRequest, services: ServicesDep, tenant_id: TenantDep) -> ErasureOut:
    for attempt in range(1, _ATTEMPTS + 1):
        with services.session_factory() as session:
            try:
                erased = erase_subject(session=session, tenant_id=tenant_id, subject=body.subject)
                session.commit()
            except OperationalError as exc:
                session.rollback()
                retry = isinstance(exc.orig, DeadlockDetected | SerializationFailure)
                if not retry or attempt == _ATTEMPTS:
                    raise
                log.warning(
                    "erasure deadlocked; running it again",
                    extra={"attempt": attempt, "error": type(exc.orig).__name__},
                )
                continue
            gone = delete_unreferenced(session=session, blobs=services.blobs, keys=erased.blob_keys)
        return ErasureOut(recordings_deleted=erased.recordings, blobs_deleted=len(gone))
    raise AssertionError("unreachable: the last attempt returns or raises")
