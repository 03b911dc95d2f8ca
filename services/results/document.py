"""A result's JSON written from the pipeline's document, without building the model first.

The frame-by-frame comparison (the default options: most comparisons) assembles
its result as JSON-ready Python: a *document*. Validating that document into a
``ComparisonResult`` and dumping the model again cost more than half of its
numerics (0.27 + 0.16 ms against 2.2 ms in process at 50 markers; 0.8 + 0.37 ms
in a busy worker), to check what the pipeline itself had just built. So the
worker writes the document with orjson (0.05 ms), and the model is built only
when something reads its fields (``services.analysis.pipeline.Analysis.result``).

What makes that safe: the document holds every field of the model, in the
model's field order, with each value already in its JSON form, so its bytes are
the ones ``ComparisonResult.model_validate(document).to_json()`` would write.
``tests/results/test_document.py`` proves it byte for byte on the corpus and on
generated edge cases (undefined values, still and missing markers, gaps), and
every test that reads ``analyse``'s result validates the same document.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np
import orjson
from pydantic import BaseModel

from services.results.model import ComparisonResult


def _json_default(value: Any) -> Any:
    if isinstance(value, BaseModel):
        # The options: a validated model, written as the result's model would write it.
        return value.model_dump(mode="json")
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not part of a result document")


def _default_json(name: str) -> Any:
    field = ComparisonResult.model_fields[name]
    value = field.get_default(call_default_factory=True)
    return value.model_dump(mode="json") if isinstance(value, BaseModel) else value


# The top level in the model's order; a field missing from a document takes its default.
_FIELDS: Final = tuple(ComparisonResult.model_fields)
_REQUIRED: Final = frozenset(
    name for name, field in ComparisonResult.model_fields.items() if field.is_required()
)
_DEFAULTS: Final = {name: _default_json(name) for name in _FIELDS if name not in _REQUIRED}


def document_json(document: dict[str, Any]) -> bytes:
    """The JSON ``ComparisonResult.model_validate(document).to_json()`` writes, directly.

    ``document``: the result's fields, JSON-ready, each nested object's keys in
    its model's order; the top level in any order. Raises ``KeyError`` naming a
    required field it lacks and ``ValueError`` for a field the model does not have.
    """
    extra = document.keys() - ComparisonResult.model_fields.keys()
    if extra:
        raise ValueError(f"not fields of a result: {sorted(extra)}")
    ordered = {
        name: document[name] if name in document or name in _REQUIRED else _DEFAULTS[name]
        for name in _FIELDS
    }
    return orjson.dumps(ordered, default=_json_default)
