"""The options of a comparison, versioned so that stored options stay readable."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from services.errors import FieldError, InvalidOptions


class ComparisonOptionsV1(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    schema_version: Literal[1] = 1
    method: Literal["frame_by_frame"] = "frame_by_frame"


def validate_options(raw: dict[str, Any] | None) -> dict[str, Any]:
    """The options with every default filled in; raises ``InvalidOptions`` naming the bad fields."""
    try:
        options = ComparisonOptionsV1.model_validate({} if raw is None else raw)
    except ValidationError as exc:
        raise InvalidOptions(
            [
                FieldError(field=".".join(str(part) for part in e["loc"]), message=e["msg"])
                for e in exc.errors()
            ]
        ) from None
    return options.model_dump()
