"""Alembic environment: which database, and the models to compare against.

The URL, first found wins: ``alembic -x url=...``; the config's
``sqlalchemy.url`` as set by code (``services.db.migrate``); the settings
(``DATABASE_URL``).
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context

import services.db.models  # noqa: F401  (registers the tables on Base.metadata)
from services.db.base import Base
from services.db.session import make_engine
from services.settings import get_settings, to_sqlalchemy_url

config = context.config
if config.config_file_name is not None:  # the alembic command line, not services.db.migrate
    fileConfig(config.config_file_name, disable_existing_loggers=False)


def _url() -> str:
    url = context.get_x_argument(as_dictionary=True).get("url") or config.get_main_option(
        "sqlalchemy.url"
    )
    # Without either, DATABASE_URL must be set (sqlalchemy_url() says so if not).
    return to_sqlalchemy_url(url) if url else get_settings().sqlalchemy_url()


def run_offline() -> None:
    context.configure(
        url=_url(),
        target_metadata=Base.metadata,
        literal_binds=True,
        compare_type=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    engine = make_engine(_url(), pool_pre_ping=False)
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection, target_metadata=Base.metadata, compare_type=True
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        engine.dispose()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
