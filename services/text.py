"""Text that PostgreSQL can store: the constrained string every request model uses.

PostgreSQL's ``text`` and ``jsonb`` hold no NUL character (``\\u0000`` in
JSON parses fine in Python, and the INSERT then fails), so a string a client
sends that reaches the database is checked where it is parsed: a 422 naming
the field, not a 500 from the database. The pattern is in the JSON Schema too,
so the API description says it and generated clients and fuzzers know it.
"""

from __future__ import annotations

from typing import Annotated, Final

from pydantic import AfterValidator, Field

NUL_FREE_PATTERN: Final = r"^[^\x00]*$"
NOT_STORABLE: Final = "holds a NUL character, which cannot be stored"


def storable(value: str) -> str:
    # A validator rather than Field(pattern=...): pydantic's pattern message
    # would quote the pattern, NUL and all, instead of saying what is wrong.
    if "\x00" in value:
        raise ValueError(NOT_STORABLE)
    return value


# Any string of a request that is stored or compared with stored text.
StoredStr = Annotated[
    str, AfterValidator(storable), Field(json_schema_extra={"pattern": NUL_FREE_PATTERN})
]

__all__ = ["NOT_STORABLE", "NUL_FREE_PATTERN", "StoredStr", "storable"]
