"""The report page and the CSV, served by the real stack and opened in headless Chromium.

Chromium cannot send the bearer key, so the page is fetched with the key and
opened from a file: that also shows it needs nothing from the network. The
page holds no script (headless Chromium's --dump-dom and --screenshot need
scripting on, so it cannot simply be switched off): the DOM Chromium built has
no script element, and its charts are the served markup's.
"""

from __future__ import annotations

import csv
import io
import uuid
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from services.c3d.write import write_c3d
from services.comparisons import create_comparison
from services.db.models import DEFAULT_TENANT_ID
from services.db.session import make_engine, make_session_factory
from services.report.markers import CSV_COLUMNS
from services.report.svg import MAX_POINTS
from services.synth import synth_rowing
from services.synth.perturb import parse_perturbation
from tests.e2e.client import assert_problem, upload, wait_for
from tests.e2e.stack import Stack
from tests.report.browser import Chromium, chromium  # noqa: F401 (a fixture)
from tests.report.conftest import HOSTILE
from tests.report.dom import Element, bars, elements, point_count, polylines
from tests.report.png import read_png

WIDTH, HEIGHT = 1280, 2400
BAR_GREY = (0x8F, 0xA3, 0xB8)  # svg rect.bar in services/report/style.py
CHOSEN_BLUE = (0x1F, 0x5F, 0xA8)  # rect.bar.chosen


def _compare(
    api: httpx.Client, reference: str, candidate: str, options: dict[str, Any]
) -> dict[str, Any]:
    response = api.post(
        "/v1/comparisons",
        json={"reference_id": reference, "candidate_id": candidate, "options": options},
    )
    assert response.status_code == 202, response.text
    return wait_for(api, response.json()["id"], timeout_s=60.0)


@pytest.fixture(scope="module")
def rowing(api: httpx.Client, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Two synthetic rowing recordings (gaps in the reference; the candidate 0.12 s late and
    noisier), a marker of each labelled as a script tag, compared at their best lag."""
    folder = tmp_path_factory.mktemp("rowing")
    reference = synth_rowing(strokes=6, gap_fraction=0.03, seed=11)
    candidate = synth_rowing(
        strokes=6, noise_mm=2.0, perturbations=(parse_perturbation("delay:0.12"),), seed=11
    )
    labels = (HOSTILE, *reference.labels[1:])
    ids = []
    for name, synth in (("reference", reference), ("candidate", candidate)):
        path = folder / f"{name}.c3d"
        write_c3d(path, synth.positions_mm, labels, synth.rate_hz, events=synth.events)
        response = upload(api, path, data={"subject": "<b>rower</b>", "session": "erg & 2026"})
        assert response.status_code in (200, 201), response.text
        ids.append(response.json()["id"])
    comparison = _compare(api, ids[0], ids[1], {"time": {"mode": "lag"}})
    assert comparison["status"] == "succeeded", comparison
    return comparison


@pytest.fixture(scope="module")
def walking(api: httpx.Client, treadmill_path: Path) -> dict[str, Any]:
    """The real treadmill walk against itself, cycle by cycle (each cycle vs the mean cycle)."""
    response = upload(api, treadmill_path, data={"subject": "walker"})
    assert response.status_code in (200, 201), response.text
    recording = response.json()["id"]
    comparison = _compare(api, recording, recording, {"cycles": {"mode": "events"}})
    assert comparison["status"] == "succeeded", comparison
    return comparison


def _served(api: httpx.Client, comparison_id: str, tmp_path: Path, query: str = "") -> Path:
    response = api.get(f"/v1/comparisons/{comparison_id}/report{query}")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/html")
    assert response.headers["content-security-policy"].startswith("default-src 'none'")
    page = tmp_path / "report.html"
    page.write_text(response.text, encoding="utf-8")
    return page


def _number(cell: str) -> float | None:
    return None if cell == "" else float(cell)


def _text(value: float | None) -> str:
    return "null" if value is None else repr(value)


def _by_trace(lines: list[Element]) -> Counter[tuple[str, str, str]]:
    return Counter(
        (e.attrs["data-marker"], e.attrs["data-role"], e.attrs["data-axis"]) for e in lines
    )


def test_report_renders_in_chromium_with_the_results_numbers(
    api: httpx.Client,
    rowing: dict[str, Any],
    chromium: Chromium,  # noqa: F811
    tmp_path: Path,
    report: Callable[[str], None],
) -> None:
    result = rowing["result"]
    page = _served(api, rowing["id"], tmp_path)

    shot = tmp_path / "report.png"
    shot_s = chromium.screenshot(page.as_uri(), shot, WIDTH, HEIGHT)
    image = read_png(shot.read_bytes())
    assert image.shape[:2] == (HEIGHT, WIDTH)
    rgb = image[..., :3]
    # Not blank: text, tables and charts cover a good part of the window, in many colours,
    # and the bars are there in their own fill.
    assert (rgb != 255).any(axis=2).mean() > 0.05
    assert len(np.unique(rgb.reshape(-1, 3), axis=0)) > 50
    assert (rgb == BAR_GREY).all(axis=2).sum() > 2000
    assert (rgb == CHOSEN_BLUE).all(axis=2).sum() > 500

    dom, dom_s = chromium.dump_dom(page.as_uri())
    found = elements(dom)
    labels = [e["label"] for e in result["per_marker"]]
    assert HOSTILE in labels and len(labels) == 14
    assert bars(found, "pearson") == {e["label"]: _text(e["pearson"]) for e in result["per_marker"]}
    assert bars(found, "rmse") == {e["label"]: _text(e["rmse"]) for e in result["per_marker"]}
    # The ankles stay put on an ergometer: their r is undefined (0/0), and drawn so.
    assert {e["label"] for e in result["per_marker"] if e["pearson"] is None} == {"LANK", "RANK"}

    # The 3 least similar by r, both recordings, all three axes, never over the limit.
    defined = [e for e in result["per_marker"] if e["pearson"] is not None]
    ranked = sorted(defined, key=lambda e: (e["pearson"], -e["rmse"]))
    chosen = {e["label"] for e in ranked[:3]}
    lines = polylines(found)
    traces = _by_trace(lines)
    assert set(traces) == {
        (m, r, a) for m in chosen for r in ("reference", "candidate") for a in "xyz"
    }
    assert all(0 < point_count(e) <= MAX_POINTS for e in lines)
    # The reference has gaps: some of its lines are broken into pieces; the candidate has none.
    assert max(n for (_, role, _), n in traces.items() if role == "reference") > 1
    assert all(n == 1 for (_, role, _), n in traces.items() if role == "candidate")

    # The hostile label is text, and nothing the data held became an element.
    assert not [e for e in found if e.tag in ("script", "img", "iframe", "b")]
    served = polylines(elements(page.read_text(encoding="utf-8")))
    assert [e.attrs for e in served] == [e.attrs for e in lines]
    assert any(e.tag == "text" and e.text == HOSTILE for e in found)
    assert any(e.tag == "strong" and e.text == "<b>rower</b>" for e in found)
    lag = result["alignment"]["time"]["lag_frames"]
    assert lag == 12  # the candidate starts 0.12 s later at 100 Hz
    assert f"({lag} frames, 0.120 s)" in dom
    report(f"report: chromium screenshot {shot_s:.1f} s, dump-dom {dom_s:.1f} s")


def test_cycles_report_overlays_the_mean_cycles(
    api: httpx.Client,
    walking: dict[str, Any],
    chromium: Chromium,  # noqa: F811
    tmp_path: Path,
) -> None:
    cycles = walking["result"]["cycles"]
    assert cycles["points"] == 101 and cycles["reference"]["count"] == 10
    page = _served(api, walking["id"], tmp_path, "?markers=lasis,RASIS")
    dom, _ = chromium.dump_dom(page.as_uri())
    found = elements(dom)

    mean = polylines(found, "mean-cycle")
    assert {(e.attrs["data-marker"], e.attrs["data-role"]) for e in mean} == {
        (m, r) for m in ("LASIS", "RASIS") for r in ("reference", "candidate")
    }
    assert len(mean) == 12 and all(point_count(e) == 101 for e in mean)
    # The drawn reference mean cycle is the result's: its first x at the plot's left edge.
    assert {e.attrs["data-marker"] for e in polylines(found)} == {"LASIS", "RASIS"}

    per_cycle = [e for e in found if e.tag == "rect" and e.chart == "cycle-pearson"]
    assert [float(e.attrs["data-value"]) for e in per_cycle] == [
        c["pearson"] for c in cycles["per_cycle"]
    ]
    ranks = {
        e.attrs["data-rank"]: int(e.attrs["data-index"])
        for e in per_cycle
        if "data-rank" in e.attrs
    }
    assert ranks == {"most": cycles["most_similar"], "least": cycles["least_similar"]}


def test_csv_rows_are_the_results_per_marker_values(
    api: httpx.Client, rowing: dict[str, Any]
) -> None:
    response = api.get(f"/v1/comparisons/{rowing['id']}/markers.csv")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "text/csv; charset=utf-8"
    assert "attachment" in response.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(response.text)))
    assert tuple(rows[0]) == CSV_COLUMNS
    per_marker = rowing["result"]["per_marker"]
    assert [row["label"] for row in rows] == [e["label"] for e in per_marker]
    for row, entry in zip(rows, per_marker, strict=True):
        assert int(row["frames"]) == entry["frames"]
        for name in ("pearson", "mse", "rmse", "mae", "rmse_pct_rom", "cmc"):
            assert _number(row[name]) == entry[name], name
        for name in ("a1", "a0", "r2"):
            assert _number(row[name]) == entry["linear_fit"][name], name
        values = entry["per_axis"]  # each indicator as [x, y, z]
        for a, axis in enumerate("xyz"):
            for name in ("pearson", "mse", "mae", "rmse_pct_rom", "cmc"):
                assert _number(row[f"{axis}_{name}"]) == values[name][a], (axis, name)
            for name in ("a1", "a0", "r2"):
                assert _number(row[f"{axis}_{name}"]) == values["linear_fit"][name][a]
    # An undefined value is an empty cell: the ankles' r, which never moved.
    ankles = [row for row in rows if row["label"] in ("LANK", "RANK")]
    assert len(ankles) == 2 and all(row["pearson"] == "" for row in ankles)


def test_an_unknown_marker_is_named_in_a_422(api: httpx.Client, walking: dict[str, Any]) -> None:
    response = api.get(f"/v1/comparisons/{walking['id']}/report", params={"markers": "LASIS,NOPE"})
    body = assert_problem(response, 422, "unknown_marker")
    assert "'NOPE'" in body["detail"] and body["unknown"] == ["NOPE"]
    assert body["errors"][0]["field"] == "markers" and body["errors"][0]["in"] == "query"


def test_another_tenants_or_an_unknown_comparison_is_404(
    api: httpx.Client,
    other_tenant_api: httpx.Client,
    anonymous_api: httpx.Client,
    rowing: dict[str, Any],
) -> None:
    for path in ("report", "markers.csv"):
        mine = f"/v1/comparisons/{rowing['id']}/{path}"
        assert_problem(other_tenant_api.get(mine), 404, "comparison_not_found")
        assert_problem(api.get(f"/v1/comparisons/{uuid.uuid4()}/{path}"), 404)
        assert_problem(anonymous_api.get(mine), 401)


def test_a_comparison_without_a_result_is_409_naming_its_status(
    api: httpx.Client, stack: Stack, rowing: dict[str, Any]
) -> None:
    # Queued: a row no worker has been told of (the sweeper would, after 30 s).
    engine = make_engine(stack.database_url)
    try:
        with make_session_factory(engine)() as session:
            queued = create_comparison(
                session=session,
                tenant_id=DEFAULT_TENANT_ID,
                reference_id=uuid.UUID(rowing["reference_id"]),
                candidate_id=uuid.UUID(rowing["candidate_id"]),
                options=None,
                callback_url=None,
            )
            session.commit()
            queued_id = queued.id
    finally:
        engine.dispose()
    # Failed: every marker weighed 0 leaves the run nothing to compare (a cutoff over
    # Nyquist, used here before, is now refused when the comparison is requested).
    labels = [entry["label"] for entry in rowing["result"]["per_marker"]]
    failed = _compare(
        api,
        rowing["reference_id"],
        rowing["candidate_id"],
        {"markers": {"weights": dict.fromkeys(labels, 0.0)}},
    )
    assert failed["status"] == "failed", failed
    assert failed["error"]["code"] == "options_not_applicable", failed
    for comparison_id, status in ((queued_id, "queued"), (failed["id"], "failed")):
        for path in ("report", "markers.csv"):
            response = api.get(f"/v1/comparisons/{comparison_id}/{path}")
            body = assert_problem(response, 409, "comparison_not_succeeded")
            assert body["comparison_status"] == status
            assert f"is {status}" in body["detail"]


def test_a_deleted_recording_leaves_the_numbers_and_says_why_nothing_is_drawn(
    api: httpx.Client, tmp_path: Path
) -> None:
    ids = []
    for seed in (21, 22):
        synth = synth_rowing(strokes=3, noise_mm=1.0, seed=seed)
        path = tmp_path / f"rower-{seed}.c3d"
        write_c3d(path, synth.positions_mm, synth.labels, synth.rate_hz)
        response = upload(api, path)
        assert response.status_code == 201, response.text
        ids.append(response.json()["id"])
    comparison = _compare(api, ids[0], ids[1], {})
    assert comparison["status"] == "succeeded", comparison
    assert api.delete(f"/v1/recordings/{ids[1]}").status_code == 204

    response = api.get(f"/v1/comparisons/{comparison['id']}/report")
    assert response.status_code == 200, response.text
    found = elements(response.text)
    per_marker = comparison["result"]["per_marker"]
    assert bars(found, "pearson") == {e["label"]: _text(e["pearson"]) for e in per_marker}
    assert polylines(found) == []
    assert "No trajectories: the candidate recording was deleted." in response.text
    csv_rows = list(
        csv.DictReader(io.StringIO(api.get(f"/v1/comparisons/{comparison['id']}/markers.csv").text))
    )
    assert len(csv_rows) == len(per_marker)


def test_a_rowing_comparison_serves_its_strokes_and_its_report_section(
    api: httpx.Client, rowing: dict[str, Any], tmp_path: Path
) -> None:
    # The handle is labelled as a script tag in these files: no label says "handle",
    # so the comparison fails naming that, and rowing.handle names it.
    ids = rowing["reference_id"], rowing["candidate_id"]
    unnamed = _compare(api, *ids, {"rowing": {}})
    assert unnamed["status"] == "failed" and unnamed["error"]["code"] == "rowing_not_applicable"
    assert "rowing.handle" in unnamed["error"]["message"]
    strokes = _compare(api, *ids, {"rowing": {"handle": HOSTILE}})
    assert strokes["status"] == "succeeded", strokes
    result = strokes["result"]
    sides = result["rowing"]
    assert sides["reference"]["handle"] == sides["candidate"]["handle"] == HOSTILE
    assert sides["reference"]["strokes"] == result["cycles"]["reference"]["count"]
    assert result["curves"]["rowing_strokes"] is True

    curves = api.get(f"/v1/comparisons/{strokes['id']}/curves")
    assert curves.status_code == 200, curves.text
    served = curves.json()["rowing_strokes"]
    for role in ("reference", "candidate"):
        rates = served[role]["rate_spm"]
        assert len(rates) == sides[role]["strokes"]
        assert np.mean(rates) == pytest.approx(sides[role]["stroke_rate_spm"]["mean"], rel=1e-9)
        frames = np.subtract(served[role]["next_catch_frame"], served[role]["catch_frame"])
        assert rates == pytest.approx(list(60.0 * 100.0 / frames), rel=1e-12)

    page = _served(api, strokes["id"], tmp_path).read_text(encoding="utf-8")
    assert "<script>" not in page
    found = elements(page)
    shown = {
        (e.attrs["data-role"], e.attrs["data-quantity"]): e.attrs["data-value"]
        for e in found
        if e.chart == "rowing-summary" and e.tag == "td" and "data-value" in e.attrs
    }
    for role in ("reference", "candidate"):
        assert shown[(role, "stroke_rate_spm")] == _text(sides[role]["stroke_rate_spm"]["mean"])
        assert shown[(role, "drive_recovery_ratio")] == _text(
            sides[role]["drive_recovery_ratio"]["mean"]
        )


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"rowing": {}, "cycles": {"mode": "marker"}}, "options.rowing"),
        ({"rowing": {}, "time": {"mode": "lag"}}, "options.rowing"),
        ({"rowing": {"handle": "OAR"}}, "options.rowing.handle"),
        ({"rowing": {"grip": "OAR"}}, "options.rowing.grip"),
        ({"markers": {"model_points": "drop"}}, "options.markers.model_points"),
        ({"markers": {"auto_map": "sometimes"}}, "options.markers.auto_map"),
    ],
)
def test_bad_rowing_and_marker_options_are_a_422_naming_the_field(
    api: httpx.Client, rowing: dict[str, Any], options: dict[str, Any], field: str
) -> None:
    ids = {"reference_id": rowing["reference_id"], "candidate_id": rowing["candidate_id"]}
    response = api.post("/v1/comparisons", json={**ids, "options": options})
    body = assert_problem(response, 422, "invalid_options")
    # The handle is missing from both recordings: named once for each.
    assert {e["field"] for e in body["errors"]} == {field}


def test_a_comparison_with_spm_serves_its_charts_from_the_stored_curves(
    api: httpx.Client, tmp_path: Path
) -> None:
    # Issue 14's late arms, uploaded, compared by the worker, and the page served.
    ids = []
    for name, perturbations in (("steady", ()), ("late", (parse_perturbation("late-arms:0.3"),))):
        synth = synth_rowing(variability=0.03, perturbations=perturbations)
        path = tmp_path / f"{name}.c3d"
        write_c3d(path, synth.positions_mm, synth.labels, synth.rate_hz)
        response = upload(api, path)
        assert response.status_code in (200, 201), response.text
        ids.append(response.json()["id"])
    options = {"cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"}, "spm": {}}
    comparison = _compare(api, ids[0], ids[1], options)
    assert comparison["status"] == "succeeded", comparison
    spm = comparison["result"]["spm"]
    assert comparison["result"]["curves"]["spm_statistic"] is True
    found = elements(_served(api, comparison["id"], tmp_path, "?markers=HANDLE,LSHO").read_text())
    for label in ("HANDLE", "LSHO"):
        (entry,) = [m for m in spm["markers"] if m["label"] == label]
        figure = [e for e in found if e.tag == "figure" and e.attrs.get("data-marker") == label
                  and e.chart == "spm"]  # fmt: skip
        assert len(figure) == 1
        inside = _descendants(figure[0])
        rects = [e for e in inside if e.tag == "rect" and "data-start-pct" in e.attrs]
        assert [
            (float(e.attrs["data-start-pct"]), float(e.attrs["data-end-pct"])) for e in rects
        ] == [(c["start_pct"], c["end_pct"]) for c in entry["clusters"]]
        (threshold,) = [e for e in inside if e.tag == "line" and "data-threshold" in e.attrs]
        assert float(threshold.attrs["data-threshold"]) == entry["threshold"]
        # The statistic curve came from the stored curves: one point per cycle point.
        (curve,) = [e for e in inside if e.tag == "polyline"]
        assert point_count(curve) == spm["points"] == 101
    assert _by_label(spm, "HANDLE")["clusters"] and _by_label(spm, "LSHO")["clusters"] == []
    difference = comparison["result"]["difference"]
    cells = {
        (e.attrs["data-marker"], e.attrs["data-quantity"]): e.attrs["data-value"]
        for e in found
        if e.tag == "td" and e.chart is None and "data-quantity" in e.attrs
        and "data-marker" in e.attrs
    }  # fmt: skip
    assert cells[("pooled", "timing")] == _text(difference["pooled"]["timing"])
    handle = _by_label({"markers": difference["per_marker"]}, "HANDLE")
    assert cells[("HANDLE", "timing")] == _text(handle["timing"]) and handle["timing"] > 0


def _by_label(section: dict[str, Any], label: str) -> dict[str, Any]:
    (entry,) = [m for m in section["markers"] if m["label"] == label]
    return entry


def _descendants(element: Element) -> list[Element]:
    found, stack = [], list(element.children)
    while stack:
        e = stack.pop()
        found.append(e)
        stack += e.children
    return found
