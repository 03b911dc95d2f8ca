"""API keys: random, shown once, stored as a hash; revocation and the local first key."""

from __future__ import annotations

import base64
import re
from datetime import timedelta

import pytest
from sqlalchemy import select, text
from sqlalchemy.orm import Session

from services.db.models import DEFAULT_TENANT_ID, TenantRow, utcnow
from services.db.models_keys import ApiKeyRow
from services.keys import (
    KEY_PREFIX,
    AmbiguousKey,
    KeyNotFound,
    add_key,
    authenticate,
    bootstrap_key,
    create_key,
    hash_key,
    list_keys,
    revoke_key,
)

pytestmark = pytest.mark.timeout(60)


def test_a_key_is_32_random_bytes_in_urlsafe_base64_and_only_its_hash_is_stored(
    session: Session,
) -> None:
    row, key = create_key(session=session, tenant_name="lab-a", name="ci")
    assert key.startswith(KEY_PREFIX)
    body = key.removeprefix(KEY_PREFIX)
    assert re.fullmatch(r"[A-Za-z0-9_-]{43}", body)
    assert len(base64.urlsafe_b64decode(body + "=")) == 32
    assert row.key_hash == hash_key(key) and len(row.key_hash) == 64
    assert row.prefix == key[:12] and body[8:] not in row.prefix
    stored = session.execute(text("SELECT row_to_json(k)::text FROM api_keys k")).scalars().all()
    assert all(body not in line for line in stored)
    assert create_key(session=session, tenant_name="lab-a")[1] != key


def test_create_key_makes_the_tenant_once(session: Session) -> None:
    first, _ = create_key(session=session, tenant_name="lab-new")
    second, _ = create_key(session=session, tenant_name="lab-new")
    assert first.tenant_id == second.tenant_id
    names = session.scalars(select(TenantRow.name).where(TenantRow.name == "lab-new")).all()
    assert names == ["lab-new"]


def test_authenticate_names_the_tenant_of_an_active_key_only(session: Session) -> None:
    row, key = create_key(session=session, tenant_name="lab-b")
    owner = authenticate(session=session, key=key)
    assert owner is not None and owner.tenant_id == row.tenant_id and owner.key_id == row.id
    assert authenticate(session=session, key=key + "x") is None
    assert authenticate(session=session, key=key.removeprefix(KEY_PREFIX)) is None
    revoke_key(session=session, ref=str(row.id))
    assert authenticate(session=session, key=key) is None


def test_last_used_is_written_at_most_once_a_minute(session: Session) -> None:
    row, key = add_key(session=session, tenant_id=DEFAULT_TENANT_ID)
    assert row.last_used_at is None
    authenticate(session=session, key=key)
    session.refresh(row)
    first = row.last_used_at
    assert first is not None
    authenticate(session=session, key=key)
    session.refresh(row)
    assert row.last_used_at == first
    row.last_used_at = utcnow() - timedelta(minutes=5)
    session.flush()
    authenticate(session=session, key=key)
    session.refresh(row)
    assert row.last_used_at is not None and row.last_used_at >= first  # written again


def test_revoke_by_prefix_keeps_the_first_revocation_time(session: Session) -> None:
    row, _ = create_key(session=session, tenant_name="lab-c")
    revoked = revoke_key(session=session, ref=row.prefix)
    when = revoked.revoked_at
    assert when is not None
    assert revoke_key(session=session, ref=row.prefix).revoked_at == when
    with pytest.raises(KeyNotFound):
        revoke_key(session=session, ref="c3d_nothing")


def test_a_prefix_two_keys_share_is_refused_as_ambiguous(session: Session) -> None:
    first, _ = create_key(session=session, tenant_name="lab-d")
    second, _ = create_key(session=session, tenant_name="lab-d")
    second.prefix = first.prefix
    session.flush()
    with pytest.raises(AmbiguousKey):
        revoke_key(session=session, ref=first.prefix)
    assert revoke_key(session=session, ref=str(second.id)).id == second.id


def test_list_keys_shows_prefixes_and_tenants_never_keys(session: Session) -> None:
    _, key = create_key(session=session, tenant_name="lab-e", name="robot")
    listing = list_keys(session=session, tenant_name="lab-e")
    assert [(item.tenant, item.key.name) for item in listing] == [("lab-e", "robot")]
    assert listing[0].key.prefix == key[:12]
    assert not hasattr(listing[0].key, "key")


def test_the_first_local_start_gets_a_key_and_later_starts_do_not(session: Session) -> None:
    session.execute(text("UPDATE api_keys SET revoked_at = now() WHERE revoked_at IS NULL"))
    key = bootstrap_key(session=session)
    assert key is not None
    owner = authenticate(session=session, key=key)
    assert owner is not None and owner.tenant_id == DEFAULT_TENANT_ID
    assert bootstrap_key(session=session) is None
    names = session.scalars(select(ApiKeyRow.name).where(ApiKeyRow.revoked_at.is_(None))).all()
    assert names == ["local default"]
