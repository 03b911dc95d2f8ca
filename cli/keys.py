"""``c3dsim keys create|revoke|list``: the service's API keys, against DATABASE_URL."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime

from sqlalchemy.exc import SQLAlchemyError
from sqlalchemy.orm import Session

from cli.common import BadInput, table
from services.db.session import make_engine, make_session_factory
from services.errors import DomainError
from services.keys import create_key, list_keys, revoke_key
from services.settings import get_settings


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = commands.add_parser(
        "keys",
        help="create, revoke and list API keys",
        description="Manage the service's API keys in the database DATABASE_URL names. "
        "A key is shown once, when it is created; the database keeps only its hash.",
    )
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    create = actions.add_parser("create", help="make a key for a tenant (created if new)")
    create.add_argument("--tenant", required=True, metavar="NAME")
    create.add_argument("--name", metavar="LABEL", help="what the key is for")
    create.set_defaults(run=_create)

    revoke = actions.add_parser("revoke", help="revoke a key: it stops working at once")
    revoke.add_argument("ref", metavar="PREFIX_OR_ID", help="the key's prefix or id")
    revoke.set_defaults(run=_revoke)

    list_ = actions.add_parser("list", help="list keys (never the keys themselves)")
    list_.add_argument("--tenant", metavar="NAME")
    list_.set_defaults(run=_list)


@contextmanager
def _session() -> Iterator[Session]:
    settings = get_settings()
    if settings.database_url is None:
        raise BadInput("DATABASE_URL is not set (the database holding the keys)")
    engine = make_engine(settings.database_url)
    try:
        with make_session_factory(engine)() as session:
            yield session
    except DomainError as exc:
        raise BadInput(exc.message) from exc
    except SQLAlchemyError as exc:
        raise BadInput(f"the database refused: {type(exc).__name__}") from exc
    finally:
        engine.dispose()


def _create(args: argparse.Namespace) -> int:
    with _session() as session:
        row, key = create_key(session=session, tenant_name=args.tenant, name=args.name)
        session.commit()
    print(key)
    print(
        f"key {row.id} (prefix {row.prefix}) for tenant {args.tenant!r}: "
        "keep it now, it is not shown again",
        file=sys.stderr,
    )
    return 0


def _revoke(args: argparse.Namespace) -> int:
    with _session() as session:
        row = revoke_key(session=session, ref=args.ref)
        session.commit()
    print(f"revoked {row.id} (prefix {row.prefix}) at {row.revoked_at:%Y-%m-%d %H:%M:%S %Z}")
    return 0


def _when(moment: datetime | None) -> str:
    return "-" if moment is None else f"{moment:%Y-%m-%d %H:%M}"


def _list(args: argparse.Namespace) -> int:
    with _session() as session:
        listing = list_keys(session=session, tenant_name=args.tenant)
    rows = [
        [
            str(item.key.id),
            item.key.prefix,
            item.tenant,
            item.key.name or "",
            _when(item.key.created_at),
            _when(item.key.last_used_at),
            "revoked " + _when(item.key.revoked_at) if item.key.revoked_at else "active",
        ]
        for item in listing
    ]
    header = ["id", "prefix", "tenant", "name", "created", "last used", "status"]
    for line in table(header, rows, indent=""):
        print(line)
    return 0
