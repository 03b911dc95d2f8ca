"""Running the Alembic migrations from code (the runner, the tests)."""

from __future__ import annotations

from pathlib import Path
from typing import Final

from alembic import command
from alembic.config import Config

from services.settings import to_sqlalchemy_url

MIGRATIONS: Final = Path(__file__).resolve().parents[2] / "migrations"


def alembic_config(url: str) -> Config:
    """The configuration ``alembic.ini`` describes, for ``url``."""
    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    config.set_main_option("path_separator", "os")
    # The config is an INI file in memory: a '%' (URL-encoded passwords) would
    # start an interpolation.
    config.set_main_option("sqlalchemy.url", to_sqlalchemy_url(url).replace("%", "%%"))
    return config


def upgrade(url: str, revision: str = "head") -> None:
    command.upgrade(alembic_config(url), revision)


def downgrade(url: str, revision: str) -> None:
    command.downgrade(alembic_config(url), revision)
