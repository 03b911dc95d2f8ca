"""JSON text from outside (a form field, a cursor), parsed within bounds.

``json.loads`` recurses once per nested bracket, so 20,000 ``[`` raise
``RecursionError`` (or, deeper, crash the interpreter); it also accepts
``NaN``, ``Infinity`` and numbers such as ``1e400`` that become infinities,
none of which PostgreSQL's JSONB can hold. ``parse_json`` measures the
nesting first, with a linear scan that does not recurse, and refuses
non-finite numbers while parsing: every refusal is a ``JSONTextError``
(a ``ValueError``) with a message for the person who sent the text.
"""

from __future__ import annotations

import json
import math
from typing import Any, Final

# Deep enough for any metadata a person writes, far from the interpreter's limit.
MAX_DEPTH: Final = 32
# Python refuses integers longer than this itself (sys.int_info); say so plainly.
_MAX_INT_DIGITS: Final = 4300


class JSONTextError(ValueError):
    """The text is not JSON this service accepts; the message says why."""


def nesting_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in ``text``, brackets in strings not counted.

    Linear and iterative: it never recurses, whatever the input.
    """
    depth = deepest = 0
    in_string = escaped = False
    for char in text:
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == '"':
            in_string = True
        elif char in "[{":
            depth += 1
            deepest = max(deepest, depth)
        elif char in "]}":
            depth -= 1
    return deepest


def _refuse_constant(name: str) -> Any:
    raise JSONTextError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise JSONTextError(f"the number {text[:40]} is too large")
    return value


def _bounded_int(text: str) -> int:
    if len(text.lstrip("-")) > _MAX_INT_DIGITS:
        raise JSONTextError(f"a number has more than {_MAX_INT_DIGITS} digits")
    return int(text)


def parse_json(text: str | bytes, *, max_depth: int = MAX_DEPTH) -> Any:
    """The value ``text`` holds; ``JSONTextError`` if it is not JSON within the bounds."""
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError:
            raise JSONTextError("not UTF-8 text") from None
    if nesting_depth(text) > max_depth:
        raise JSONTextError(f"nested deeper than {max_depth} levels")
    try:
        return json.loads(
            text,
            parse_constant=_refuse_constant,
            parse_float=_finite_float,
            parse_int=_bounded_int,
        )
    except JSONTextError:
        raise
    except ValueError as exc:  # json.JSONDecodeError included
        raise JSONTextError(f"not valid JSON ({exc})") from None


__all__ = ["MAX_DEPTH", "JSONTextError", "nesting_depth", "parse_json"]
