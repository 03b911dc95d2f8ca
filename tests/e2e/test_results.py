"""The result as served: its size, its digits, its curves, and results stored by older versions.

The 52-marker gait pair of issue 10 (S4-AMGait03 against S4-AMGait07), through
the real stack: the bytes the API sends for a finished comparison, its model
points kept (all 52 compared, as the paper did), frame by frame and with cycles,
against the budget of 0.75 KB (1.1 KB with cycles) per compared marker plus 5 KB.
"""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.analysis.pipeline import analyse
from services.c3d import read_c3d
from services.comparisons import ALGORITHM_VERSION
from services.indicators import compare
from services.options import parse_options, validate_options
from services.synth import LateArms, synth_rowing, write_synth
from tests.e2e.client import assert_problem, compare_ids, upload, wait_for
from tests.e2e.db import run_sql
from tests.e2e.stack import REPO, Stack

pytestmark = pytest.mark.timeout(180)

GAIT = "c3d-parser/tests/data/Sydney/dynamic"
KB = 1000  # bytes: the budget's kilobyte, the stricter of the two readings
# Model points kept: the pair's 52 points (36 of them Plug-in Gait segment
# frames, set aside by default since c3dsim-4) are what these tests measure.
KEEP = {"markers": {"model_points": "keep"}}
CYCLES = {"cycles": {"mode": "auto"}, **KEEP}


@pytest.fixture(scope="module")
def gait_files(corpus: Path) -> tuple[Path, Path]:
    return corpus / GAIT / "S4-AMGait03.c3d", corpus / GAIT / "S4-AMGait07.c3d"


@pytest.fixture(scope="module")
def gait_ids(api: httpx.Client, gait_files: tuple[Path, Path]) -> tuple[str, str]:
    ids = []
    for path in gait_files:
        response = upload(api, path)
        assert response.status_code in (200, 201), response.text
        ids.append(response.json()["id"])
    return ids[0], ids[1]


def _finished(api: httpx.Client, ids: tuple[str, str], options: dict[str, Any]) -> str:
    created = api.post(
        "/v1/comparisons",
        json={"reference_id": ids[0], "candidate_id": ids[1], "options": options},
    )
    assert created.status_code == 202, created.text
    done = wait_for(api, created.json()["id"], timeout_s=60.0)
    assert done["status"] == "succeeded", done
    return str(done["id"])


@pytest.fixture(scope="module")
def default_id(api: httpx.Client, gait_ids: tuple[str, str]) -> str:
    return _finished(api, gait_ids, KEEP)


@pytest.fixture(scope="module")
def cycles_id(api: httpx.Client, gait_ids: tuple[str, str]) -> str:
    return _finished(api, gait_ids, CYCLES)


def _numbers(value: Any) -> Iterator[float]:
    if isinstance(value, float):
        yield value
    elif isinstance(value, dict):
        for item in value.values():
            yield from _numbers(item)
    elif isinstance(value, list):
        for item in value:
            yield from _numbers(item)


def test_the_gait_pair_is_served_within_the_size_budget(
    api: httpx.Client, default_id: str, cycles_id: str, report: Callable[[str], None]
) -> None:
    sizes = {}
    for name, comparison_id, per_marker in (
        ("default", default_id, 0.75 * KB),
        ("cycles", cycles_id, 1.1 * KB),
    ):
        served = api.get(f"/v1/comparisons/{comparison_id}")
        assert served.status_code == 200
        body = served.json()
        markers = body["result"]["markers_compared"]
        assert markers == 52
        sizes[name] = len(served.content)
        assert sizes[name] <= per_marker * markers + 5 * KB, (name, sizes[name])
        # Nothing per frame or per cycle point is left in it: only the curves hold those.
        assert all(len(v) <= 3 for v in _lists(body["result"])), name
        for part in ("difference", "progression"):
            # As the stored JSON writes them (no spaces), within the sizes above.
            sizes[f"{name}.{part}"] = len(_compact(body["result"][part]))
    assert sizes["default.difference"] == len("null")  # with cycles only, unless asked
    report(
        f"result size, 52-marker gait pair as served: default {sizes['default']} B "
        f"(budget {0.75 * KB * 52 + 5 * KB:.0f}), cycles {sizes['cycles']} B "
        f"(budget {1.1 * KB * 52 + 5 * KB:.0f}), of which difference "
        f"{sizes['cycles.difference']} B and progression {sizes['cycles.progression']} B"
    )


def _compact(value: Any) -> bytes:
    return json.dumps(value, separators=(",", ":"), ensure_ascii=False).encode()


def _lists(value: Any) -> Iterator[list[Any]]:
    """Every list of numbers in a result (labels and other lists of text left out)."""
    if isinstance(value, dict):
        for item in value.values():
            yield from _lists(item)
    elif isinstance(value, list):
        if value and all(isinstance(v, int | float) or v is None for v in value):
            yield value
        for item in value:
            yield from _lists(item)


def test_every_number_keeps_12_significant_digits_of_the_papers_own(
    api: httpx.Client, default_id: str, gait_files: tuple[Path, Path]
) -> None:
    result = api.get(f"/v1/comparisons/{default_id}").json()["result"]
    paper = compare(read_c3d(gait_files[0]), read_c3d(gait_files[1]))

    def digits12(value: float | None) -> float | None:
        return None if value is None else float(f"{value:.12g}")

    assert result["indicators"]["pearson"] == digits12(paper.pearson)
    assert result["indicators"]["mse"] == digits12(paper.mse_mm2)
    assert result["indicators"]["rmse"] == digits12(paper.rmse_mm)
    for served, own in zip(result["per_marker"], paper.per_marker, strict=True):
        assert served["label"] == own.label and served["frames"] == own.frames
        assert (served["pearson"], served["mse"]) == (digits12(own.pearson), digits12(own.mse_mm2))
        assert served["per_axis"]["pearson"] == [digits12(r) for r in own.axis_pearson]
    # And never more than 12: the shortest text of every float has at most 12 digits.
    for value in _numbers(result):
        mantissa = repr(value).split("e")[0].replace("-", "").replace(".", "").strip("0")
        assert len(mantissa) <= 12, value


def test_the_cli_prints_the_result_the_api_serves(
    api: httpx.Client, default_id: str, gait_files: tuple[Path, Path]
) -> None:
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "cli",
            "compare",
            *map(str, gait_files),
            "--json",
            "--options",
            json.dumps(KEEP),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
        check=True,
    )
    served = api.get(f"/v1/comparisons/{default_id}").json()["result"]
    assert json.loads(done.stdout) == served
    assert served["algorithm_version"] == ALGORITHM_VERSION and served["schema_version"] == 2


def test_the_mean_cycles_are_served_as_curves_and_match_the_normalised_cycle(
    api: httpx.Client, cycles_id: str, gait_files: tuple[Path, Path]
) -> None:
    result = api.get(f"/v1/comparisons/{cycles_id}").json()["result"]
    assert result["curves"] == {
        "mean_cycle": True,
        "dtw_path": False,
        "rowing_strokes": False,
        "spm_statistic": False,
    }
    labels = [m["label"] for m in result["per_marker"]]
    curves = api.get(f"/v1/comparisons/{cycles_id}/curves")
    assert curves.status_code == 200, curves.text
    body = curves.json()
    assert body["labels"] == labels and body["dtw_path"] is None
    mean = body["mean_cycle"]
    assert mean["points"] == 101

    # One cycle in each file: its mean cycle is that cycle, linearly resampled
    # to 101 points between its first and last frame (formula written here).
    for role, path in (("reference", gait_files[0]), ("candidate", gait_files[1])):
        (cycle,) = result["cycles"][role]["cycles"]
        recording = read_c3d(path)
        t = np.linspace(cycle["start"], cycle["end"], 101)
        for label in ("LHEE", "RTOE", "PELO"):
            column = recording.labels.index(label)
            expected = np.column_stack(
                [
                    np.interp(t, np.arange(recording.frames), recording.positions_mm[:, column, a])
                    for a in range(3)
                ]
            )
            served = np.array(mean[role][label], dtype=float)
            assert served == pytest.approx(expected, abs=0.0051), (role, label)

    raw = api.get(f"/v1/comparisons/{cycles_id}/curves", params={"format": "npz"})
    assert raw.status_code == 200 and raw.headers["content-type"] == "application/x-npz"
    with np.load(io.BytesIO(raw.content), allow_pickle=False) as arrays:
        stack = arrays["mean_cycle_reference"]
        assert stack.dtype == np.float32 and stack.shape == (101, 52, 3)
        assert list(arrays["labels"]) == labels
        served = np.array(mean["reference"][labels[0]], dtype=float)
        assert stack[:, 0] == pytest.approx(served, abs=0.0051)


def test_a_comparison_without_curves_answers_404_problem_json(
    api: httpx.Client, default_id: str
) -> None:
    assert api.get(f"/v1/comparisons/{default_id}").json()["result"]["curves"] is None
    assert_problem(api.get(f"/v1/comparisons/{default_id}/curves"), 404, "no_curves")
    assert_problem(api.get(f"/v1/comparisons/{uuid.uuid4()}/curves"), 404, "comparison_not_found")


def _schema1(reference: Path, candidate: Path) -> dict[str, Any]:
    """A result as c3dsim-2 stored it: schema 1, per-axis objects, prose, mean cycles inside."""
    found = compare(read_c3d(reference), read_c3d(candidate)).to_dict()
    labels = [m["label"] for m in found["per_marker"]]
    curve = [[float(i), 2.0 * i, None] for i in range(101)]
    return {
        **found,
        "algorithm_version": "c3dsim-2",
        "options": validate_options(CYCLES),
        "alignment": {"time": {"mode": "cycles"}, "space": {"mode": "none"}},
        "undefined": {"per_axis.y.pearson": "no marker moves along y in either recording"},
        "cycles": {
            "pairing": "mean",
            "points": 101,
            "reference": {"count": 1, "source": "events", "detail": {}, "cycles": []},
            "candidate": {"count": 1, "source": "events", "detail": {}, "cycles": []},
            "per_cycle": [],
            "summary": {
                key: {"mean": None, "sd": None, "cycles": 0}
                for key in ("pearson", "mse", "rmse", "mae")
            },
            "most_similar": None,
            "least_similar": None,
            "mean_cycle": {
                "reference": {label: curve for label in labels},
                "candidate": {label: curve for label in labels},
            },
        },
    }


def test_a_result_stored_by_c3dsim_2_is_served_in_its_own_schema(
    stack: Stack, api: httpx.Client, gait_ids: tuple[str, str], gait_files: tuple[Path, Path]
) -> None:
    comparison_id = compare_ids(api, *gait_ids)["id"]
    old = _schema1(*gait_files)
    # As if computed before this version: the row c3dsim-2 wrote, and current.
    run_sql(
        stack.database_url,
        """
        INSERT INTO comparison_results
            (id, comparison_id, algorithm_version, result, pearson, mse, rmse, coverage,
             frames_compared, markers_compared, ezc3d_version, numpy_version, duration_ms)
        SELECT gen_random_uuid(), id, 'c3dsim-2', CAST(:result AS json), pearson, mse, rmse,
               coverage, frames_compared, markers_compared, 'old', 'old', 1.0
        FROM comparisons WHERE id = CAST(:id AS uuid)
        """,
        id=comparison_id,
        result=json.dumps(old),
    )
    run_sql(
        stack.database_url,
        "UPDATE comparisons SET algorithm_version = 'c3dsim-2' WHERE id = CAST(:id AS uuid)",
        id=comparison_id,
    )
    served = api.get(f"/v1/comparisons/{comparison_id}").json()
    assert served["algorithm_version"] == "c3dsim-2"
    assert served["result"] == old  # schema 1, exactly as it was stored
    assert served["result"]["schema_version"] == 1

    # The report and the CSV read it through the typed reader; its curves come from inside it.
    page = api.get(f"/v1/comparisons/{comparison_id}/report")
    assert page.status_code == 200, page.text
    assert 'data-chart="mean-cycle"' in page.text
    csv_text = api.get(f"/v1/comparisons/{comparison_id}/markers.csv").text
    first = csv_text.splitlines()[1].split(",")
    assert first[0] == old["per_marker"][0]["label"]
    assert float(first[1]) == old["per_marker"][0]["pearson"]
    curves = api.get(f"/v1/comparisons/{comparison_id}/curves").json()
    label = old["per_marker"][0]["label"]
    points = curves["mean_cycle"]["candidate"][label]
    assert points[50][:2] == [50.0, 100.0] and points[50][2] is None
    assert not any(
        isinstance(v, float) and not math.isfinite(v) for v in _numbers(curves["mean_cycle"])
    )


def test_a_comparison_with_spm_stores_the_spm_and_its_statistic_curves(
    api: httpx.Client, stack: Stack, tmp_path: Path
) -> None:
    """Through the real stack: the worker's result equals ``analyse`` on the same files, and
    the curves endpoint serves each marker's T² by label (float32 stored)."""
    files = []
    for name, perturbations in (("rower.c3d", []), ("late-arms.c3d", [LateArms(0.3)])):
        path = tmp_path / name
        write_synth(path, synth_rowing(variability=0.03, perturbations=perturbations))
        files.append(path)
    ids = []
    for path in files:
        uploaded = upload(api, path)
        assert uploaded.status_code in (200, 201), uploaded.text
        ids.append(uploaded.json()["id"])
    options = {"cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"}, "spm": {}}
    comparison_id = _finished(api, (ids[0], ids[1]), options)
    result = api.get(f"/v1/comparisons/{comparison_id}").json()["result"]
    local = analyse(read_c3d(files[0]), read_c3d(files[1]), parse_options(options)).to_dict()
    assert result["spm"] == local["spm"] and result["difference"] == local["difference"]
    handle = next(m for m in result["spm"]["markers"] if m["label"] == "HANDLE")
    assert handle["clusters"] and result["curves"]["spm_statistic"] is True
    served = api.get(f"/v1/comparisons/{comparison_id}/curves")
    assert served.status_code == 200, served.text
    statistic = served.json()["spm_statistic"]
    assert statistic["statistic"] == "T2" and statistic["points"] == 101
    curve = np.array(statistic["markers"]["HANDLE"], dtype=float)
    assert curve.max() == pytest.approx(handle["max_statistic"], rel=1e-5)
    # Every pool child imported spm1d when it started, before any comparison ran.
    ready = stack.wait_for_log("worker", lambda r: r.get("msg") == "spm1d warmed up")
    assert ready and all(float(r["spm_warm_up_s"]) > 0.0 for r in ready)  # type: ignore[arg-type]
