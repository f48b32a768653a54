"""The checked-in spec equals the app's (regenerate with `python -m app openapi`)."""

from __future__ import annotations

import json

from app.api.openapi_cmd import DEFAULT_OUT, render, spec


def test_openapi_file_matches_the_app() -> None:
    assert DEFAULT_OUT.is_file(), "openapi/openapi.json missing; run `python -m app openapi`"
    assert DEFAULT_OUT.read_text() == render(spec()), (
        "openapi/openapi.json is out of date; run `python -m app openapi`"
    )


def test_spec_has_stable_operation_ids_and_examples() -> None:
    doc = json.loads(DEFAULT_OUT.read_text())
    ops = {op["operationId"] for path in doc["paths"].values() for op in path.values()}
    assert {"localize", "add_reference", "list_references", "delete_reference", "rebuild_index",
            "get_job", "compare_backends", "health", "ready", "metrics"} <= ops  # fmt: skip
    body = doc["paths"]["/localize"]["post"]["requestBody"]["content"]
    assert "multipart/form-data" in body and "image/jpeg" in body
    assert "example" in doc["components"]["schemas"]["LocalizeResponse"]
