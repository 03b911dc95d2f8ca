"""The comparison lifecycle over HTTP: queued, computed by the worker, read back and listed."""

from __future__ import annotations

import json
import subprocess
import sys
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.analysis.pipeline import analyse
from services.c3d import read_c3d
from services.c3d.write import write_c3d
from services.comparisons import ALGORITHM_VERSION
from services.indicators import compare
from services.options import parse_options, validate_options
from tests.e2e.client import assert_problem, compare_ids, wait_for
from tests.e2e.stack import REPO

pytestmark = pytest.mark.timeout(120)


def _core_result(body: dict[str, Any]) -> dict[str, Any]:
    """The API's result, which names the algorithm version its comparison says."""
    result = dict(body["result"])
    assert result["algorithm_version"] == body["algorithm_version"] == ALGORITHM_VERSION
    return result


def _digits12(value: float | None) -> float | None:
    return None if value is None else float(f"{value:.12g}")


def _extends(actual: Any, expected: Any, path: str = "result") -> None:
    """``actual`` holds everything ``expected`` holds, equal (dicts may hold more keys)."""
    if isinstance(expected, dict):
        assert isinstance(actual, dict), path
        for key, value in expected.items():
            assert key in actual, f"{path}.{key} is missing"
            _extends(actual[key], value, f"{path}.{key}")
    elif isinstance(expected, list):
        assert isinstance(actual, list) and len(actual) == len(expected), path
        for index, (got, want) in enumerate(zip(actual, expected, strict=True)):
            _extends(got, want, f"{path}[{index}]")
    else:
        assert actual == expected, f"{path}: {actual!r} != {expected!r}"


def test_comparison_goes_from_queued_to_succeeded_with_the_core_indicators(
    api: httpx.Client,
    recordings: dict[str, dict[str, Any]],
    reference_file: Path,
    candidate_file: Path,
) -> None:
    ids = {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }
    response = api.post("/v1/comparisons", json=ids)
    assert response.status_code == 202, response.text
    created = response.json()
    assert created["status"] == "queued"
    assert response.headers["location"] == f"/v1/comparisons/{created['id']}"

    done = wait_for(api, created["id"])
    assert done["status"] == "succeeded", done
    assert done["error"] is None
    reference, candidate = read_c3d(reference_file), read_c3d(candidate_file)
    expected = compare(reference, candidate).to_dict()
    # Default options: the paper's result, every number of it (to 12 significant
    # digits), and more beside it.
    served = _core_result(done)
    for key in ("frames_compared", "markers_compared", "unmatched"):
        assert served[key] == expected[key], key
    # The paper's warnings, and beside them the progression's when the walk's common
    # translation dominates r (issue 14: these files walk overground).
    progressed = [w for w in served["warnings"] if w.startswith("The common translation")]
    assert [w for w in served["warnings"] if w not in progressed] == expected["warnings"]
    assert len(progressed) == int(served["progression"]["dominates"])
    for key in ("pearson", "mse", "rmse"):
        assert served["indicators"][key] == _digits12(expected["indicators"][key])
        for axis in ("x", "y", "z"):
            assert served["per_axis"][axis][key] == _digits12(expected["per_axis"][axis][key])
    for got, want in zip(served["per_marker"], expected["per_marker"], strict=True):
        assert (got["label"], got["frames"]) == (want["label"], want["frames"])
        for key in ("pearson", "mse", "rmse"):
            assert got[key] == _digits12(want[key]), (got["label"], key)
    assert served == analyse(reference, candidate, parse_options({})).to_dict()
    assert done["result"]["options"] == validate_options({})
    assert done["indicators"] == {
        "pearson": _digits12(expected["indicators"]["pearson"]),
        "mse": _digits12(expected["indicators"]["mse"]),
        "rmse": _digits12(expected["indicators"]["rmse"]),
        "coverage": _digits12(expected["coverage"]),
        "frames_compared": expected["frames_compared"],
        "markers_compared": expected["markers_compared"],
    }
    created_at, started_at, finished_at = (
        datetime.fromisoformat(done[key]) for key in ("created_at", "started_at", "finished_at")
    )
    assert created_at <= started_at <= finished_at


def test_cli_compare_json_gives_the_same_indicators_as_the_api(
    api: httpx.Client,
    recordings: dict[str, dict[str, Any]],
    reference_file: Path,
    candidate_file: Path,
) -> None:
    # Must-show 1: the API's result is what `c3dsim compare --json` prints.
    done = compare_ids(api, recordings["reference"]["id"], recordings["candidate"]["id"])
    c3dsim = Path(sys.executable).with_name("c3dsim")  # the console script beside python
    cli = subprocess.run(
        [str(c3dsim), "compare", "--json", str(reference_file), str(candidate_file)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert _core_result(done) == json.loads(cli.stdout)


def test_comparison_of_uploaded_files_in_one_multipart_request(
    api: httpx.Client,
    recordings: dict[str, dict[str, Any]],
    reference_file: Path,
    candidate_file: Path,
) -> None:
    with open(reference_file, "rb") as ref, open(candidate_file, "rb") as cand:
        response = api.post(
            "/v1/comparisons",
            files={
                "reference": (reference_file.name, ref),
                "candidate": (candidate_file.name, cand),
            },
            data={"options": '{"method": "frame_by_frame"}'},
        )
    assert response.status_code == 202, response.text
    created = response.json()
    # The files were stored as recordings first, deduplicated like any upload.
    assert created["reference_id"] == recordings["reference"]["id"]
    assert created["candidate_id"] == recordings["candidate"]["id"]
    assert wait_for(api, created["id"])["status"] == "succeeded"


def test_a_comparison_with_no_common_markers_fails_with_its_reason(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], tmp_path: Path
) -> None:
    stranger = tmp_path / "stranger.c3d"
    rng = np.random.default_rng(5)
    write_c3d(stranger, rng.normal(size=(50, 3, 3)) * 100.0, ["ALIEN1", "ALIEN2", "ALIEN3"], 50.0)
    with open(stranger, "rb") as file:
        uploaded = api.post("/v1/recordings", files={"file": (stranger.name, file)})
    assert uploaded.status_code == 201, uploaded.text
    done = compare_ids(api, recordings["reference"]["id"], uploaded.json()["id"])
    assert done["status"] == "failed"
    assert done["error"]["code"] == "no_common_markers"
    assert done["error"]["message"]
    assert done["result"] is None and done["indicators"] is None


def test_list_comparisons_filters_sorts_and_pages(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], tmp_path: Path, reference_file: Path
) -> None:
    # A recording of its own, so that the listing holds exactly what this test made.
    own = tmp_path / "own.c3d"
    own.write_bytes(reference_file.read_bytes() + b"\0\0")
    with open(own, "rb") as file:
        mine = api.post(
            "/v1/recordings", files={"file": (own.name, file)}, data={"subject": "lister"}
        ).json()["id"]
    candidate = recordings["candidate"]["id"]
    same = compare_ids(api, mine, mine)  # identical: r = 1, MSE = 0
    forward = compare_ids(api, mine, candidate)
    backward = compare_ids(api, candidate, mine)
    made = {same["id"], forward["id"], backward["id"]}

    def listed(**params: Any) -> list[dict[str, Any]]:
        response = api.get("/v1/comparisons", params=params)
        assert response.status_code == 200, response.text
        items: list[dict[str, Any]] = response.json()["items"]
        return items

    by_recording = listed(recording_id=mine)
    assert {c["id"] for c in by_recording} == made
    assert [c["id"] for c in by_recording] == [backward["id"], forward["id"], same["id"]]
    assert {c["id"] for c in listed(subject="lister")} == made
    assert {c["id"] for c in listed(recording_id=mine, status="succeeded")} == made
    assert listed(recording_id=mine, status="failed") == []

    by_mse = listed(recording_id=mine, sort="mse")
    assert by_mse[0]["id"] == same["id"] and by_mse[0]["indicators"]["mse"] == 0.0
    mses = [c["indicators"]["mse"] for c in by_mse]
    assert mses == sorted(mses)
    pearsons = [c["indicators"]["pearson"] for c in listed(recording_id=mine, sort="-pearson")]
    assert pearsons == sorted(pearsons, reverse=True)
    assert pearsons[0] == pytest.approx(1.0)
    assert "result" not in by_mse[0]  # the listing carries the pooled indicators only

    first = api.get("/v1/comparisons", params={"recording_id": mine, "sort": "-rmse", "limit": 2})
    page = first.json()
    assert len(page["items"]) == 2 and page["next_cursor"]
    rest = api.get(
        "/v1/comparisons",
        params={"recording_id": mine, "sort": "-rmse", "limit": 2, "cursor": page["next_cursor"]},
    ).json()
    assert len(rest["items"]) == 1 and rest["next_cursor"] is None
    rmses = [c["indicators"]["rmse"] for c in page["items"] + rest["items"]]
    assert rmses == sorted(rmses, reverse=True)


def test_an_unknown_sort_names_the_parameter(api: httpx.Client) -> None:
    body = assert_problem(api.get("/v1/comparisons", params={"sort": "speed"}), 422)
    assert body["errors"][0]["field"] == "sort"


def test_invalid_options_are_refused_naming_the_field(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    ids = {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }
    before = api.get("/v1/comparisons", params={"limit": 500}).json()["items"]

    wrong_method = api.post("/v1/comparisons", json={**ids, "options": {"method": "dtw"}})
    body = assert_problem(wrong_method, 422, "invalid_options")
    assert [e["field"] for e in body["errors"]] == ["options.method"]

    unknown = api.post("/v1/comparisons", json={**ids, "options": {"window": 3}})
    body = assert_problem(unknown, 422, "invalid_options")
    assert [e["field"] for e in body["errors"]] == ["options.window"]

    missing = api.post("/v1/comparisons", json={"reference_id": ids["reference_id"]})
    body = assert_problem(missing, 422, "validation_error")
    assert [e["field"] for e in body["errors"]] == ["candidate_id"]

    assert api.get("/v1/comparisons", params={"limit": 500}).json()["items"] == before


def test_unknown_ids_answer_404_problems(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    nobody = "4d1f6b4e-8c53-4a8e-9d6c-3a1f2b7e9c10"
    assert_problem(api.get(f"/v1/recordings/{nobody}"), 404, "recording_not_found")
    assert_problem(api.get(f"/v1/recordings/{nobody}/file"), 404, "recording_not_found")
    assert_problem(api.get(f"/v1/comparisons/{nobody}"), 404, "comparison_not_found")
    missing_candidate = api.post(
        "/v1/comparisons",
        json={"reference_id": recordings["reference"]["id"], "candidate_id": nobody},
    )
    body = assert_problem(missing_candidate, 404, "recording_not_found")
    assert nobody in body["detail"]
    assert_problem(api.get("/v1/no-such-thing"), 404, "not_found")
    malformed = assert_problem(api.get("/v1/comparisons/not-a-uuid"), 422, "validation_error")
    assert malformed["errors"][0]["field"] == "comparison_id"


def test_prefer_wait_answers_once_the_comparison_has_finished(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    ids = {
        "reference_id": recordings["candidate"]["id"],
        "candidate_id": recordings["reference"]["id"],
    }
    created = api.post("/v1/comparisons", json=ids)
    assert created.status_code == 202
    # One request instead of a polling loop: it returns when the worker is done.
    waited = api.get(created.headers["location"], headers={"Prefer": "wait=20"})
    assert waited.status_code == 200
    assert waited.headers["preference-applied"] == "wait=20"
    assert waited.json()["status"] == "succeeded"
    assert waited.json()["result"]["per_marker"]


def test_a_comparison_with_options_states_them_and_its_algorithm_version(
    api: httpx.Client,
    recordings: dict[str, dict[str, Any]],
    reference_file: Path,
    candidate_file: Path,
) -> None:
    options = {"time": {"mode": "lag", "max_lag_s": 0.5}, "space": {"mode": "translation"}}
    ids = {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }
    response = api.post("/v1/comparisons", json={**ids, "options": options})
    assert response.status_code == 202, response.text
    done = wait_for(api, response.json()["id"])
    assert done["status"] == "succeeded", done
    result = done["result"]
    assert result["algorithm_version"] == ALGORITHM_VERSION == done["algorithm_version"]
    assert result["options"] == validate_options(options)
    reference, candidate = read_c3d(reference_file), read_c3d(candidate_file)
    expected = analyse(reference, candidate, parse_options(options)).to_dict()
    assert result == expected
    assert result["alignment"]["time"]["mode"] == "lag"
    assert done["indicators"]["pearson"] == expected["indicators"]["pearson"]


def test_marker_labels_in_options_are_checked_against_the_recordings(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    ids = {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }
    labels = recordings["reference"]["markers"]
    unknown = api.post(
        "/v1/comparisons",
        json={**ids, "options": {"markers": {"subset": [labels[0], "NOSE"]}}},
    )
    body = assert_problem(unknown, 422, "invalid_options")
    assert [e["field"] for e in body["errors"]] == ["options.markers.subset.1"]
    assert "NOSE" in body["errors"][0]["message"]


def test_options_the_recordings_cannot_satisfy_fail_the_comparison_with_the_reason(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    # Valid options that name only markers the files have, but weigh every one
    # of them 0: only the run, once markers are paired, finds nothing to compare.
    # (A cutoff above Nyquist is refused at request time: test_options_fit_api.py.)
    labels = recordings["reference"]["markers"]
    options = {"markers": {"weights": dict.fromkeys(labels, 0.0)}}
    ids = {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }
    response = api.post("/v1/comparisons", json={**ids, "options": options})
    assert response.status_code == 202, response.text
    done = wait_for(api, response.json()["id"])
    assert done["status"] == "failed"
    assert done["error"]["code"] == "options_not_applicable"
    assert "weight of 0" in done["error"]["message"]
