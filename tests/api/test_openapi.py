"""The API description is the contract: complete, with valid examples, and errors as problems."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import jsonschema
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from pydantic import SecretStr

from api.app import create_app
from api.openapi import OPTIONS_EXAMPLES
from api.problems import CODES, MEDIA_TYPE
from services.options import parse_options
from services.settings import Settings

PROBLEM_REF = "#/components/schemas/Problem"


@pytest.fixture(scope="module")
def app() -> FastAPI:
    # No lifespan: the description needs no server.
    return create_app(Settings())


@pytest.fixture(scope="module")
def spec(app: FastAPI) -> dict[str, Any]:
    return app.openapi()


def operations(spec: dict[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            yield path, method, operation


def resolved(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` with the spec's components beside it, so that ``$ref``s resolve."""
    return {**schema, "components": spec["components"]}


def walk(node: Any, where: str = "") -> Iterator[tuple[str, Any]]:
    yield where, node
    if isinstance(node, dict):
        for key, value in node.items():
            yield from walk(value, f"{where}/{key}")
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from walk(value, f"{where}/{index}")


def test_every_error_response_is_a_problem_with_its_codes(spec: dict[str, Any]) -> None:
    for path, method, operation in operations(spec):
        for status, response in operation["responses"].items():
            if not status.startswith(("4", "5")):
                continue
            content = response.get("content", {})
            assert list(content) == [MEDIA_TYPE], (method, path, status, content)
            assert content[MEDIA_TYPE]["schema"] == {"$ref": PROBLEM_REF}, (method, path, status)
            for code in CODES.get(int(status), {}):
                assert f"`{code}`" in response["description"], (method, path, status, code)


def test_fastapis_json_validation_error_is_gone(spec: dict[str, Any]) -> None:
    text = str(spec)
    assert "HTTPValidationError" not in text
    assert "#/components/schemas/ValidationError" not in text


def test_the_shared_errors_are_declared_where_they_can_happen(spec: dict[str, Any]) -> None:
    for path, method, operation in operations(spec):
        declared = set(operation["responses"])
        if operation.get("security"):
            assert {"401", "429"} <= declared, (method, path)
        if "requestBody" in operation:
            assert {"400", "413", "415", "422"} <= declared, (method, path)
        if any(p["in"] == "path" for p in operation.get("parameters", [])):
            assert {"404", "422"} <= declared, (method, path)


def test_metrics_is_open_unless_a_token_is_set(spec: dict[str, Any]) -> None:
    assert spec["paths"]["/metrics"]["get"]["security"] == []
    with_token = create_app(Settings(metrics_token=SecretStr("s3cret"))).openapi()
    operation = with_token["paths"]["/metrics"]["get"]
    assert operation["security"] == [{"metrics_token": []}]
    assert "401" in operation["responses"]


def test_options_are_typed_schema_2_with_defaults(spec: dict[str, Any]) -> None:
    schemas = spec["components"]["schemas"]
    options = spec["components"]["schemas"]["ComparisonCreate"]["properties"]["options"]
    refs = [choice.get("$ref") for choice in options["anyOf"]]
    assert "#/components/schemas/ComparisonOptionsV2" in refs
    v2 = schemas["ComparisonOptionsV2"]
    assert v2["properties"]["schema_version"]["default"] == 2
    assert v2["additionalProperties"] is False
    cycles = schemas["CycleOptions"]["properties"]
    assert cycles["event_label"]["default"] == "Foot Strike"
    assert cycles["points"]["default"] == 101
    assert 'schema_version": 1' not in str(options.get("description", ""))


def test_every_example_validates_against_its_schema(spec: dict[str, Any]) -> None:
    checked = 0
    for where, node in walk(spec):
        if not isinstance(node, dict) or "examples" not in node:
            continue
        examples = node["examples"]
        if not isinstance(examples, list) or where.endswith("/properties"):
            continue
        schema = {key: value for key, value in node.items() if key != "examples"}
        for example in examples:
            jsonschema.validate(example, resolved(spec, schema))
            checked += 1
    for _where, node in walk(spec):
        if isinstance(node, dict) and "example" in node and "schema" in node:
            jsonschema.validate(node["example"], resolved(spec, node["schema"]))
            checked += 1
    assert checked >= len(OPTIONS_EXAMPLES) + 10, checked


def test_the_options_examples_are_accepted_by_the_api_itself() -> None:
    # The JSON Schema cannot state every rule (cycles exclude a time alignment, ...).
    for example in OPTIONS_EXAMPLES:
        assert parse_options(example).schema_version == 2


def test_the_result_describes_spm_difference_and_progression(spec: dict[str, Any]) -> None:
    schemas = spec["components"]["schemas"]
    result = schemas["ComparisonResult"]["properties"]
    assert {"spm", "difference", "progression"} <= result.keys()
    markers = schemas["SpmResult"]["properties"]["markers"]["items"]["anyOf"]
    assert {m["$ref"].rsplit("/", 1)[-1] for m in markers} == {
        "MarkerNotTested",
        "MarkerTtest",
        "MarkerHotelling",
    }
    assert set(schemas["ProgressionResult"]["required"]) == {"threshold", "dominates"}
    assert schemas["CurvesInfo"]["properties"]["spm_statistic"]["default"] is False
    # The options' schema states that spm needs cycles (or rowing), as the API refuses.
    options = resolved(spec, {"$ref": "#/components/schemas/ComparisonOptionsV2"})
    assert jsonschema.Draft202012Validator(options).is_valid({"spm": {}, "rowing": {}})
    for refused in ({"spm": {}}, {"spm": {}, "cycles": {"mode": "whole"}}):
        assert not jsonschema.Draft202012Validator(options).is_valid(refused)


def test_no_bare_object_where_the_shape_is_known(spec: dict[str, Any]) -> None:
    """Requests, responses and errors: every object has properties or a typed value.

    Allowed bare: `metadata` and the per-marker gap breakdowns (what the uploader
    or the reader wrote, free-form by design).
    """
    free_form = ("metadata", "per_marker", "events", "payload", "request", "undefined")
    bare = []
    for where, node in walk(spec):
        if not isinstance(node, dict) or node.get("type") != "object":
            continue
        typed = any(
            key in node
            for key in ("properties", "additionalProperties", "oneOf", "anyOf", "allOf", "$ref")
        )
        open_map = node.get("additionalProperties") is True and "properties" not in node
        if (
            (not typed or open_map)
            and not where.rsplit("/", 3)[-1].startswith(free_form)
            and not any(f"/{name}" in where for name in free_form)
        ):
            bare.append(where)
    assert bare == []


def test_the_docs_pages_load_their_assets_from_this_server(app: FastAPI) -> None:
    client = TestClient(app)  # no lifespan: the pages need no server
    for page in ("/docs", "/redoc"):
        html = client.get(page).text
        assert "cdn." not in html and "https://" not in html.replace(
            "https://fastapi.tiangolo.com", ""
        ), page
    for asset in ("swagger-ui-bundle.js", "swagger-ui.css", "redoc.standalone.js"):
        response = client.get(f"/docs/assets/{asset}")
        assert response.status_code == 200 and len(response.content) > 10_000, asset
