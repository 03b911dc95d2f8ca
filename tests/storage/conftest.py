"""Storage tests parse real files in one sandbox per run."""

from tests.reading import sandbox  # noqa: F401  (a fixture)
