"""``c3dsim keys create|revoke|list``: the service's API keys, in the service's database.

That is DATABASE_URL's, or with it unset the embedded PostgreSQL that ``make
run`` keeps in the data directory (C3DSIM_DATA_DIR, ``./data`` by default):
joined while ``make run`` serves, started for the command and stopped after
when it does not. Which one was used is said on stderr, every time.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime

from sqlalchemy.engine import make_url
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
        description="Manage the service's API keys in the database DATABASE_URL names or, "
        "with DATABASE_URL unset, in the embedded PostgreSQL `make run` keeps in the data "
        "directory (C3DSIM_DATA_DIR, ./data by default; started for the command if `make run` "
        "is not running). A key is shown once, when it is created; the database keeps only "
        "its hash.",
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
def _database_url() -> Iterator[str]:
    """DATABASE_URL, or the embedded database of ``make run`` (running it meanwhile)."""
    settings = get_settings()
    if settings.database_url is not None:
        shown = make_url(settings.database_url).render_as_string(hide_password=True)
        _say(f"the database DATABASE_URL names ({shown})")
        yield settings.database_url
        return
    try:
        from devstack.servers import (
            embedded_pgdata,
            embedded_postgres_exists,
            embedded_postgres_running,
            start_postgres,
        )
    except ImportError as exc:  # an install without the `embedded` group (the image)
        raise BadInput(
            "DATABASE_URL is not set (the database holding the keys), and the embedded "
            f"servers of `make run` are not installed here ({exc.name} is missing)"
        ) from exc
    data_dir = settings.data_dir
    pgdata = embedded_pgdata(data_dir)
    if not embedded_postgres_exists(data_dir):
        raise BadInput(
            f"DATABASE_URL is not set and {data_dir.resolve()} holds no embedded database: "
            "`make run` makes one there on its first start (C3DSIM_DATA_DIR names another "
            "data directory; DATABASE_URL another server)"
        )
    if embedded_postgres_running(data_dir):
        _say(f"the embedded PostgreSQL in {pgdata} (running: `make run` serves it)")
    else:
        _say(
            f"the embedded PostgreSQL in {pgdata} (`make run` is not running: "
            "started for this command, stopped after)"
        )
    handle = start_postgres(data_dir)
    try:
        yield handle.url
    finally:
        handle.stop()


def _say(database: str) -> None:
    print(f"c3dsim keys: using {database}", file=sys.stderr, flush=True)


@contextmanager
def _session() -> Iterator[Session]:
    with _database_url() as url:
        engine = make_engine(url)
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
