"""The API description (``/openapi.json``) as the contract, and its docs pages, offline.

FastAPI derives most of the description from the routes; this module adds what
it cannot know and corrects what it gets wrong for this API:

* every error response is ``application/problem+json`` with the ``Problem``
  schema and the codes it can carry (``api.problems.CODES``), FastAPI's
  ``HTTPValidationError`` in ``application/json`` replaced by the real 422;
* the responses every route shares are declared where they apply: 401 and 429
  where a key is needed, 400/413/415 where a body is read, 422 where an input
  is validated, 503 where a database is used;
* ``options`` and ``result``, plain dicts at run time (the domain validates
  options itself, and stores them as given), are typed in the description
  (``OptionsJSON``, ``ResultJSON``);
* ``/metrics`` is declared open unless the deployment sets its token.

``/docs`` (Swagger UI) and ``/redoc`` load their scripts from this server
(the files ship in the ``fastapi-offline`` package), never from a CDN: they
work on a lab network without internet.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Annotated, Any, Final

import fastapi_offline
from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, GetJsonSchemaHandler, TypeAdapter
from pydantic.json_schema import JsonSchemaValue
from pydantic_core import CoreSchema

from api.problems import CODES, MEDIA_TYPE, ProblemDocument
from services.options import ComparisonOptionsV1, ComparisonOptionsV2
from services.results.legacy import ComparisonResultV1
from services.results.model import ComparisonResult
from services.settings import Settings

STATIC_URL: Final = "/docs/assets"
_STATIC_DIR: Final = Path(fastapi_offline.__file__).parent / "static"


class DocumentedAs:
    """``Annotated[dict[str, Any], DocumentedAs(T)]``: validated as a dict, described as ``T``."""

    def __init__(self, described: Any) -> None:
        self._adapter: TypeAdapter[Any] = TypeAdapter(described)

    def __get_pydantic_json_schema__(
        self, core_schema: CoreSchema, handler: GetJsonSchemaHandler
    ) -> JsonSchemaValue:
        return handler(self._adapter.core_schema)


# The one declaration of the result's shape in the description: the typed result
# this version writes (schema 2) or, for comparisons computed before it, the shape
# they were stored in (schema 1, served as stored).
RESULT_MODEL: Final = ComparisonResult | ComparisonResultV1

# Schema 2 first: what a client should send. Schema 1 (the paper, exactly) is still read.
OptionsJSON = Annotated[dict[str, Any], DocumentedAs(ComparisonOptionsV2 | ComparisonOptionsV1)]
ResultJSON = Annotated[dict[str, Any], DocumentedAs(RESULT_MODEL)]

# Valid options of schema 2 (the spec test validates them against the schema
# and parses them as the API does).
OPTIONS_EXAMPLES: Final[list[dict[str, Any]]] = [
    {},
    {
        "schema_version": 2,
        "preprocess": {"fill_gaps": {"max_frames": 10}, "lowpass": {"cutoff_hz": 6.0}},
        "cycles": {"mode": "auto", "event_label": "Foot Strike"},
        "space": {"mode": "translation"},
    },
    {
        "schema_version": 2,
        "time": {"mode": "lag", "max_lag_s": 0.5},
        "markers": {"subset": ["LASI", "RASI", "LKNE", "RKNE"]},
        "window": {"reference": {"start_s": 0.5, "end_s": 4.0}},
    },
    {"cycles": {"mode": "events"}, "spm": {"alpha": 0.05, "test": "hotellings2"}},
]

_PROBLEM_REF: Final = {"$ref": "#/components/schemas/Problem"}
_RETRY_AFTER: Final = {
    "Retry-After": {"description": "seconds to wait", "schema": {"type": "integer"}}
}
_TITLES: Final = {
    400: "The body is not well-formed",
    401: "No valid API key",
    404: "Not found",
    409: "Conflict",
    413: "The body is too large",
    415: "Unsupported media type",
    422: "Invalid input",
    429: "Too many requests",
    503: "A server the API needs is unreachable",
}
_DEPENDENCY_FREE: Final = frozenset({"/healthz"})


_COMPONENTS: list[type[BaseModel]] = []


def component(model: type[BaseModel]) -> dict[str, str]:
    """A ``$ref`` to ``model`` among the description's schemas, for a hand-written body."""
    if model not in _COMPONENTS:
        _COMPONENTS.append(model)
    return {"$ref": f"#/components/schemas/{model.__name__}"}


def _add_components(schemas: dict[str, Any], models: list[type[BaseModel]]) -> None:
    for model in models:
        schema = model.model_json_schema(ref_template="#/components/schemas/{model}", by_alias=True)
        for name, definition in schema.pop("$defs", {}).items():
            schemas.setdefault(name, definition)
        schemas[model.__name__] = schema


def problem_response(status: int, description: str | None = None) -> dict[str, Any]:
    """The description of an error response: the Problem schema and the status's codes."""
    codes = CODES.get(status, {})
    listed = "; ".join(f"`{code}`: {meaning}" for code, meaning in codes.items())
    text = description or _TITLES.get(status, "Error")
    return {
        "description": f"{text}. Codes: {listed}." if listed else text,
        "content": {
            MEDIA_TYPE: {
                "schema": _PROBLEM_REF,
                **({"example": _example(status, next(iter(codes)))} if codes else {}),
            }
        },
    }


def _example(status: int, code: str) -> dict[str, Any]:
    return {
        "type": f"tag:c3dsim,2026:problems/{code}",
        "title": _TITLES.get(status, "Error"),
        "status": status,
        "detail": CODES[status][code],
        "instance": "/v1/...",
        "code": code,
        "request_id": "3f2c0d9a1b7e4c55a0e1d2c3b4a59687",
    }


def _ensure(responses: dict[str, Any], status: int) -> None:
    key = str(status)
    declared = responses.get(key)
    if declared is None:
        responses[key] = problem_response(status)
        return
    # A route's own description stays; its content becomes the Problem.
    own = declared.get("description")
    generic = own in (None, "", "Validation Error", "Successful Response")
    declared.update(problem_response(status, None if generic else own))
    declared.pop("$ref", None)


def _operation(path: str, method: str, operation: dict[str, Any], settings: Settings) -> None:
    responses: dict[str, Any] = operation.setdefault("responses", {})
    parameters = operation.get("parameters", [])
    has_body = "requestBody" in operation
    if path == "/metrics":
        token = settings.metrics_token
        if token is None or not token.get_secret_value():
            operation["security"] = []  # open: an internal network's scraper
        else:
            _ensure(responses, 401)
    elif operation.get("security"):
        _ensure(responses, 401)
        _ensure(responses, 429)
        responses["429"]["headers"] = _RETRY_AFTER
    if has_body:
        for status in (400, 413, 415, 422):
            _ensure(responses, status)
    if parameters or has_body:
        _ensure(responses, 422)
    if any(p.get("in") == "path" for p in parameters):
        _ensure(responses, 404)
    if any(p.get("name", "").lower() == "idempotency-key" for p in parameters):
        _ensure(responses, 409)
    if path not in _DEPENDENCY_FREE and path != "/metrics":
        _ensure(responses, 503)
    # Whatever a route declared by hand: an error is a problem document.
    for key in list(responses):
        if key[:1] in {"4", "5"}:
            _ensure(responses, int(key))


def _examples(schemas: dict[str, Any]) -> None:
    options = schemas.get("ComparisonOptionsV2")
    if options is not None:
        options["examples"] = copy.deepcopy(OPTIONS_EXAMPLES)
    for name in ("ComparisonCreate", "BatchCreate"):
        schema = schemas.get(name)
        if schema is not None and "options" in schema.get("properties", {}):
            schema["properties"]["options"]["examples"] = [copy.deepcopy(OPTIONS_EXAMPLES[1])]


def build(app: FastAPI, settings: Settings) -> dict[str, Any]:
    """The description of ``app``, corrected as the module docstring says."""
    spec = get_openapi(
        title=app.title,
        version=app.version,
        summary=app.summary,
        description=app.description,
        routes=app.routes,
        tags=app.openapi_tags,
    )
    schemas: dict[str, Any] = spec.setdefault("components", {}).setdefault("schemas", {})
    for unused in ("HTTPValidationError", "ValidationError"):
        schemas.pop(unused, None)
    _add_components(schemas, [ProblemDocument, *_COMPONENTS])
    schemas["Problem"] = schemas.pop("ProblemDocument")
    _examples(schemas)
    for path, methods in spec.get("paths", {}).items():
        for method, operation in methods.items():
            _operation(path, method, operation, settings)
    return spec


def install(app: FastAPI, settings: Settings) -> None:
    """Serve the corrected description and the offline docs pages; build ``app`` without docs."""
    cached: dict[str, Any] = {}

    def openapi() -> dict[str, Any]:
        if not cached:
            cached.update(build(app, settings))
        return cached

    app.openapi = openapi  # type: ignore[method-assign]
    app.mount(STATIC_URL, StaticFiles(directory=_STATIC_DIR), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return get_swagger_ui_html(
            openapi_url="/openapi.json",
            title=f"{app.title} API",
            swagger_js_url=f"{STATIC_URL}/swagger-ui-bundle.js",
            swagger_css_url=f"{STATIC_URL}/swagger-ui.css",
            swagger_favicon_url=f"{STATIC_URL}/favicon.png",
        )

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return get_redoc_html(
            openapi_url="/openapi.json",
            title=f"{app.title} API",
            redoc_js_url=f"{STATIC_URL}/redoc.standalone.js",
            redoc_favicon_url=f"{STATIC_URL}/favicon.png",
            with_google_fonts=False,
        )


__all__ = [
    "OPTIONS_EXAMPLES",
    "RESULT_MODEL",
    "DocumentedAs",
    "OptionsJSON",
    "ResultJSON",
    "build",
    "component",
    "install",
    "problem_response",
]
