"""API keys: made at random, shown once, stored only as a SHA-256 hash.

A key is ``c3d_`` + 43 characters of URL-safe base64 (32 random bytes). The
database keeps its SHA-256 and its first characters (``prefix``), which name
the key in listings and revocations without revealing it.

Why a fast hash and not bcrypt/argon2: those are slow on purpose, to make
guessing low-entropy *passwords* expensive. A key of 256 random bits cannot be
guessed whatever the hash costs, and a fast one keeps authentication to one
indexed lookup on every request.
"""

from __future__ import annotations

import contextlib
import hashlib
import secrets
import uuid
from dataclasses import dataclass
from datetime import timedelta
from typing import Final

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from services.db.models import DEFAULT_TENANT_ID, TenantRow, utcnow
from services.db.models_keys import ApiKeyRow
from services.errors import DomainError

KEY_PREFIX: Final = "c3d_"
_RANDOM_BYTES: Final = 32
# "c3d_" and 8 characters: 48 bits, plenty to tell a tenant's keys apart.
_SHOWN_CHARS: Final = len(KEY_PREFIX) + 8
# last_used_at is a hint for people, not an audit log: write it at most this often.
_LAST_USED_EVERY: Final = timedelta(minutes=1)


class KeyNotFound(DomainError):
    code = "api_key_not_found"

    def __init__(self, ref: str) -> None:
        super().__init__(f"no API key {ref!r}")


class AmbiguousKey(DomainError):
    code = "api_key_ambiguous"

    def __init__(self, ref: str, count: int) -> None:
        super().__init__(f"{count} API keys start with {ref!r}; give the key's id")


@dataclass(frozen=True, slots=True)
class KeyOwner:
    """Who a valid key speaks for."""

    key_id: uuid.UUID
    tenant_id: uuid.UUID


@dataclass(frozen=True, slots=True)
class KeyListing:
    key: ApiKeyRow
    tenant: str


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def new_key() -> str:
    return KEY_PREFIX + secrets.token_urlsafe(_RANDOM_BYTES)


def tenant_by_name(*, session: Session, name: str, create: bool = False) -> TenantRow | None:
    tenant = session.scalars(select(TenantRow).where(TenantRow.name == name)).one_or_none()
    if tenant is None and create:
        tenant = TenantRow(name=name)
        session.add(tenant)
        session.flush()
    return tenant


def create_key(
    *, session: Session, tenant_name: str, name: str | None = None
) -> tuple[ApiKeyRow, str]:
    """A new key for the tenant (created if new), and the key itself: shown once, never stored.

    Flushes, never commits.
    """
    tenant = tenant_by_name(session=session, name=tenant_name, create=True)
    assert tenant is not None
    return add_key(session=session, tenant_id=tenant.id, name=name)


def add_key(
    *, session: Session, tenant_id: uuid.UUID, name: str | None = None
) -> tuple[ApiKeyRow, str]:
    """A new key for an existing tenant, and the key itself. Flushes, never commits."""
    key = new_key()
    row = ApiKeyRow(
        tenant_id=tenant_id, name=name, prefix=key[:_SHOWN_CHARS], key_hash=hash_key(key)
    )
    session.add(row)
    session.flush()
    return row, key


def authenticate(*, session: Session, key: str) -> KeyOwner | None:
    """The owner of an active key; None for an unknown or revoked one.

    One lookup on the unique hash index. Nothing is cached, so a revocation
    takes effect on the next request.
    """
    if not key.startswith(KEY_PREFIX):
        return None
    found = session.execute(
        select(ApiKeyRow.id, ApiKeyRow.tenant_id, ApiKeyRow.last_used_at).where(
            ApiKeyRow.key_hash == hash_key(key), ApiKeyRow.revoked_at.is_(None)
        )
    ).one_or_none()
    if found is None:
        return None
    key_id, tenant_id, last_used_at = found
    now = utcnow()
    if last_used_at is None or now - last_used_at > _LAST_USED_EVERY:
        session.execute(update(ApiKeyRow).where(ApiKeyRow.id == key_id).values(last_used_at=now))
    return KeyOwner(key_id=key_id, tenant_id=tenant_id)


def revoke_key(*, session: Session, ref: str) -> ApiKeyRow:
    """Revoke the key with this id or prefix (revoking twice keeps the first time).

    Raises ``KeyNotFound`` and, for a prefix several keys share, ``AmbiguousKey``.
    Flushes, never commits.
    """
    condition = ApiKeyRow.prefix == ref
    with contextlib.suppress(ValueError):  # not an id: a prefix only
        condition = or_(condition, ApiKeyRow.id == uuid.UUID(ref))
    rows = list(session.scalars(select(ApiKeyRow).where(condition)))
    if not rows:
        raise KeyNotFound(ref)
    if len(rows) > 1:
        raise AmbiguousKey(ref, len(rows))
    row = rows[0]
    if row.revoked_at is None:
        row.revoked_at = utcnow()
        session.flush()
    return row


def list_keys(*, session: Session, tenant_name: str | None = None) -> list[KeyListing]:
    """Every key (of one tenant, if named), oldest first; never the keys themselves."""
    query = select(ApiKeyRow, TenantRow.name).join(TenantRow, TenantRow.id == ApiKeyRow.tenant_id)
    if tenant_name is not None:
        query = query.where(TenantRow.name == tenant_name)
    query = query.order_by(ApiKeyRow.created_at, ApiKeyRow.id)
    return [KeyListing(key=row, tenant=name) for row, name in session.execute(query)]


def has_active_key(*, session: Session, tenant_id: uuid.UUID | None = None) -> bool:
    query = select(ApiKeyRow.id).where(ApiKeyRow.revoked_at.is_(None))
    if tenant_id is not None:
        query = query.where(ApiKeyRow.tenant_id == tenant_id)
    return session.scalar(query.limit(1)) is not None


def bootstrap_key(*, session: Session) -> str | None:
    """A new key for the default tenant when no tenant has an active key; else None.

    For a local first start, so that a new user is not locked out. Flushes.
    """
    if has_active_key(session=session):
        return None
    _, key = add_key(session=session, tenant_id=DEFAULT_TENANT_ID, name="local default")
    return key


__all__ = [
    "KEY_PREFIX",
    "AmbiguousKey",
    "KeyListing",
    "KeyNotFound",
    "KeyOwner",
    "add_key",
    "authenticate",
    "bootstrap_key",
    "create_key",
    "has_active_key",
    "hash_key",
    "list_keys",
    "new_key",
    "revoke_key",
    "tenant_by_name",
]
