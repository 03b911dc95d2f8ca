"""The report page built from real comparisons: what it shows, and that data cannot inject."""

from __future__ import annotations

import dataclasses
import uuid
from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import analyse
from services.c3d.labels import match_keys
from services.c3d.recording import Recording
from services.options import parse_options
from services.report.data import RecordingInfo
from services.report.page import options_in_short
from services.report.svg import MAX_POINTS
from services.report.trajectories import aligned_traces
from tests.report.conftest import HOSTILE
from tests.report.dom import bars, elements, point_count, polylines
from tests.report.geometry import charts_in, problems
from tests.report.pages import LINKS, render

# Model points kept: the treadmill file's 62 points (36 of them Plug-in Gait
# segment frames) are all compared, as the tests below count them.
CYCLES = {"cycles": {"mode": "events"}, "markers": {"model_points": "keep"}}


def _page(
    reference: Recording,
    candidate: Recording,
    options: dict[str, Any],
    markers: str | None = None,
    filename: str = "walk.c3d",
) -> tuple[str, dict[str, Any]]:
    page, analysed = render(
        reference,
        candidate,
        options,
        markers,
        reference_info=RecordingInfo(uuid.UUID(int=1), filename=filename, subject="<i>anna</i>"),
        candidate_info=RecordingInfo(uuid.UUID(int=2), filename="other.c3d"),
    )
    return page, analysed.result.to_dict()


@pytest.fixture(scope="module")
def cycles_page(hostile_treadmill: Recording) -> tuple[str, dict[str, Any]]:
    # A candidate of the same walk 4 mm to the side: each of its cycles against the
    # reference's mean cycle. The hostile marker is asked for by name.
    moved = hostile_treadmill.positions_mm.copy()
    moved[..., 1] += 4.0
    candidate = dataclasses.replace(hostile_treadmill, positions_mm=moved)
    markers = f"{HOSTILE},RASIS"
    return _page(hostile_treadmill, candidate, CYCLES, markers, filename='<img src=x>"')


def test_every_compared_marker_has_its_r_and_rmse_bar(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, result = cycles_page
    found = elements(page)
    r_bars, rmse_bars = bars(found, "pearson"), bars(found, "rmse")
    assert len(result["per_marker"]) == 62
    assert r_bars == {e["label"]: repr(e["pearson"]) for e in result["per_marker"]}
    assert rmse_bars == {e["label"]: repr(e["rmse"]) for e in result["per_marker"]}


def test_labels_and_names_from_the_data_are_text_not_markup(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, _ = cycles_page
    found = elements(page)
    assert not [e for e in found if e.tag in ("script", "img", "i", "link", "iframe")]
    assert "<script>" not in page and "<img" not in page
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in page
    assert any(e.tag == "figcaption" and HOSTILE in e.text for e in found)
    assert any(e.tag == "strong" and e.text == '<img src=x>"' for e in found)
    assert any(e.tag == "strong" and e.text == "<i>anna</i>" for e in found)


def test_the_page_fetches_nothing(cycles_page: tuple[str, dict[str, Any]]) -> None:
    page, _ = cycles_page
    found = elements(page)
    assert not [e for e in found if "src" in e.attrs]
    assert {e.attrs["href"] for e in found if "href" in e.attrs} == {LINKS.csv, LINKS.result}
    (csp,) = [e for e in found if e.attrs.get("http-equiv") == "Content-Security-Policy"]
    assert csp.attrs["content"].startswith("default-src 'none'")


def test_trajectories_of_the_chosen_markers_for_both_roles_and_axes(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, _ = cycles_page
    lines = polylines(elements(page))
    drawn = {(e.attrs["data-marker"], e.attrs["data-role"], e.attrs["data-axis"]) for e in lines}
    assert drawn == {(m, r, a) for m in (HOSTILE, "RASIS") for r in ("reference", "candidate")
                     for a in "xyz"}  # fmt: skip
    for line in lines:
        assert 0 < point_count(line) == int(line.attrs["data-points"]) <= MAX_POINTS


def test_mean_cycle_polylines_have_one_point_per_normalised_sample(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, result = cycles_page
    assert result["cycles"]["points"] == 101
    lines = polylines(elements(page), "mean-cycle")
    assert {(e.attrs["data-marker"], e.attrs["data-role"]) for e in lines} == {
        (m, r) for m in (HOSTILE, "RASIS") for r in ("reference", "candidate")
    }
    assert len(lines) == 12  # no gap in a mean of ten cycles
    assert all(point_count(e) == 101 for e in lines)


def test_per_cycle_bars_mark_the_most_and_least_similar(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, result = cycles_page
    cycles = result["cycles"]
    rects = [e for e in elements(page) if e.tag == "rect" and e.chart == "cycle-pearson"]
    assert [float(e.attrs["data-value"]) for e in rects] == [
        c["pearson"] for c in cycles["per_cycle"]
    ]
    ranks = {
        e.attrs["data-rank"]: int(e.attrs["data-index"]) for e in rects if "data-rank" in e.attrs
    }
    assert ranks == {"most": cycles["most_similar"], "least": cycles["least_similar"]}


def test_the_default_markers_are_the_three_least_similar(treadmill: Recording) -> None:
    moved = treadmill.positions_mm.copy()
    moved[:, 5] += np.linspace(0.0, 30.0, len(moved))[:, None]  # one marker drifts away
    page, result = _page(treadmill, dataclasses.replace(treadmill, positions_mm=moved), {})
    ranked = sorted(result["per_marker"], key=lambda e: e["pearson"])
    expected = [e["label"] for e in ranked[:3]]
    assert expected[0] == treadmill.labels[5]
    drawn = {e.attrs["data-marker"] for e in polylines(elements(page))}
    assert drawn == set(expected)
    assert "the 3 least similar markers by r" in page


def test_a_lag_comparison_draws_the_candidate_shifted_onto_the_reference(
    treadmill: Recording,
) -> None:
    # The candidate is the reference without its first 12 frames: lag -12.
    candidate = dataclasses.replace(treadmill, positions_mm=treadmill.positions_mm[12:].copy())
    options = parse_options({"time": {"mode": "lag"}})
    result = analyse(treadmill, candidate, options)
    assert result.to_dict()["alignment"]["time"]["lag_frames"] == -12
    traces = aligned_traces(treadmill, candidate, result, options, ["LASIS", "RASIS"])
    assert traces.span_s == pytest.approx((0.12, (treadmill.frames - 1) / 100.0))
    for trace in traces.markers:
        assert np.allclose(trace.candidate_t_s, trace.reference_t_s, rtol=0, atol=1e-12)
        assert np.array_equal(trace.candidate_mm, trace.reference_mm, equal_nan=True)
        assert len(trace.reference_t_s) == treadmill.frames - 12
    assert "12 frames" in traces.note or "-12 frames" in traces.note


def test_index_by_index_covers_the_shorter_recording(treadmill: Recording) -> None:
    candidate = dataclasses.replace(treadmill, positions_mm=treadmill.positions_mm[:500].copy())
    options = parse_options({})
    result = analyse(treadmill, candidate, options)
    (trace,) = aligned_traces(treadmill, candidate, result, options, ["LASIS"]).markers
    assert len(trace.reference_t_s) == len(trace.candidate_t_s) == 500
    assert trace.reference_t_s[-1] == trace.candidate_t_s[-1] == 4.99


def test_under_auto_map_the_renamed_candidates_markers_are_drawn(treadmill: Recording) -> None:
    # The candidate's labels spelt with a dot after the side: L.ASIS for LASIS. Only
    # auto_map pairs them (by name); the trajectories must follow those pairs.
    renamed = tuple(f"{label[0]}.{label[1:]}" for label in treadmill.labels)
    candidate = dataclasses.replace(treadmill, labels=renamed, match_keys=match_keys(renamed))
    options = parse_options({"markers": {"auto_map": True}})
    result = analyse(treadmill, candidate, options)
    assert result.markers is not None and result.markers_compared == 26
    (trace,) = aligned_traces(treadmill, candidate, result, options, ["LASIS"]).markers
    column = treadmill.labels.index("LASIS")
    assert np.array_equal(trace.candidate_mm, treadmill.positions_mm[:, column], equal_nan=True)


def test_options_in_short_name_what_differs_from_the_defaults() -> None:
    assert options_in_short(parse_options({}).model_dump()).startswith("the defaults")
    short = options_in_short(
        parse_options({"cycles": {"mode": "events"}, "markers": {"map": {"A": "B"}}}).model_dump()
    )
    assert short == 'cycles.mode="events", markers.map={"A": "B"}'
    # Schema 1 meant the paper exactly, without resampling and keeping every
    # point: that is what differs.
    v1 = parse_options({"schema_version": 1, "method": "frame_by_frame"}).model_dump()
    assert options_in_short(v1) == 'markers.model_points="keep", preprocess.resample=false'


def test_no_label_of_any_chart_overlaps_another_the_plot_or_leaves_its_svg(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, _ = cycles_page
    charts = charts_in(page)
    panels = [chart for _, chart in charts if chart.plots]
    # 2 x 6 line panels, 3 bar charts and the 2 legends.
    assert len(panels) == 12 and len(charts) == 17
    assert [p for _, chart in charts for p in problems(chart)] == []
    # The y unit sits over the tick labels, above the plot area, not inside it.
    for chart in panels:
        (unit,) = [label for label in chart.labels if label.text == "mm"]
        (plot,) = chart.plots
        assert unit.box.y1 <= plot.y0 and unit.box.x1 <= plot.x0


def test_the_r_bars_say_their_scale(cycles_page: tuple[str, dict[str, Any]]) -> None:
    page, _ = cycles_page
    (note,) = [e for e in elements(page) if e.attrs.get("data-note") == "r-scale"]
    assert "1 − r on a log scale" in note.text
    # Both r charts (per marker, per cycle) print the scale under their ticks.
    assert page.count("1 − r, log scale (ticks give r)") == 2


def test_pooled_values_that_are_means_over_channels_say_so(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, result = cycles_page
    rows = [e for e in elements(page) if e.tag == "tr" and "data-indicator" in e.attrs]
    # The indicators' table (the per-cycle one has rows of the same keys, without the column).
    rows = [row for row in rows if len(row.children) == 8]
    said = {row.attrs["data-indicator"]: row.children[-1].text for row in rows}
    assert said == {
        **dict.fromkeys(("pearson", "mse", "rmse", "mae"), "from every sample at once"),
        "rmse_pct_rom": "pooled RMSE over the mean of the channels' ROM",
        **dict.fromkeys(
            ("cmc", "linear_fit.a1", "linear_fit.a0", "linear_fit.r2"), "mean over channels"
        ),
    }
    (note,) = [e for e in elements(page) if e.attrs.get("data-note") == "pooled"]
    assert "the pooled fit R² is not the square of the pooled r" in note.text
    # And so it is: the pooled R² is the mean of the 62 x 3 channels' R² (none undefined,
    # no weights), and not the pooled r squared.
    channels = [r2 for e in result["per_marker"] for r2 in e["per_axis"]["linear_fit"]["r2"]]
    assert len(channels) == 186 and None not in channels
    pooled = result["indicators"]["linear_fit"]["r2"]
    assert pooled == pytest.approx(float(np.mean(channels)), rel=1e-9)
    assert abs(pooled - result["indicators"]["pearson"] ** 2) > 0.01


def test_one_cycle_is_not_ranked_most_and_least_similar_against_itself(
    treadmill: Recording,
) -> None:
    moved = treadmill.positions_mm.copy()
    moved[..., 1] += 4.0
    candidate = dataclasses.replace(treadmill, positions_mm=moved)
    page, result = _page(treadmill, candidate, {"cycles": {"mode": "whole"}})
    cycles = result["cycles"]
    assert len(cycles["per_cycle"]) == 1 and cycles["most_similar"] == cycles["least_similar"] == 0
    found = elements(page)
    (caption,) = [e for e in found if e.attrs.get("data-caption") == "cycle-rank"]
    assert caption.text == "One cycle compared: there is no other to rank it against."
    assert "least similar: cycle" not in page and "(most similar)" not in page
    rects = [e for e in found if e.tag == "rect" and e.chart == "cycle-pearson"]
    assert len(rects) == 1 and "data-rank" not in rects[0].attrs


def test_two_cycles_or_more_name_the_most_and_least_similar(
    cycles_page: tuple[str, dict[str, Any]],
) -> None:
    page, result = cycles_page
    cycles = result["cycles"]
    assert cycles["most_similar"] != cycles["least_similar"]
    (caption,) = [e for e in elements(page) if e.attrs.get("data-caption") == "cycle-rank"]
    assert caption.text.startswith(
        f"Most similar: cycle {cycles['most_similar']}; least similar: cycle "
        f"{cycles['least_similar']}"
    )
