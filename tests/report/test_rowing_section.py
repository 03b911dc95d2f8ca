"""The report's rowing section, opened in headless Chromium: its numbers are the result's.

Two synthetic rowers (26 strokes/min, and 32 with the arms 0.3 late and a longer
drive) compared with ``{"rowing": {}}``; the page is rendered from that result
and its curves, as the API renders it, and opened from a file.
"""

from __future__ import annotations

import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import Analysis
from services.c3d.recording import Recording
from services.report.data import RecordingInfo
from services.report.svg import data_number
from services.synth import LateArms, synth_rowing
from tests.report.browser import Chromium, chromium  # noqa: F401 (a fixture)
from tests.report.dom import Element, elements, point_count
from tests.report.pages import render
from tests.report.png import read_png

OPTIONS: dict[str, Any] = {"rowing": {}}
WIDTH, HEIGHT = 1280, 3200
LEGS_TEAL = (0x17, 0x81, 0x7A)  # svg circle.peak.legs in services/report/style.py
ARMS_AMBER = (0xD6, 0x89, 0x10)  # svg circle.peak.arms


def _rower(spm: float, seed: int, **kwargs: Any) -> Recording:
    synth = synth_rowing(strokes=8, stroke_rate_spm=spm, seed=seed, **kwargs)
    return synth.as_recording()


@pytest.fixture(scope="module")
def rowed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Analysis]:
    reference = _rower(26.0, seed=3)
    candidate = _rower(32.0, seed=4, drive_fraction=0.4, perturbations=[LateArms(0.3)])
    html, analysis = render(
        reference,
        candidate,
        OPTIONS,
        reference_info=RecordingInfo(uuid.UUID(int=1), filename="erg-26.c3d"),
        candidate_info=RecordingInfo(uuid.UUID(int=2), filename="erg-32.c3d"),
    )
    page = tmp_path_factory.mktemp("rowing-report") / "report.html"
    page.write_text(html)
    return page, analysis


def _in(found: list[Element], chart: str) -> list[Element]:
    return [e for e in found if e.chart == chart]


def test_the_rowing_section_shows_the_results_numbers_in_chromium(
    rowed: tuple[Path, Analysis],
    chromium: Chromium,  # noqa: F811
    tmp_path: Path,
) -> None:
    page, analysis = rowed
    rowing = analysis.result.rowing
    assert rowing is not None and analysis.curves is not None

    shot = tmp_path / "rowing.png"
    chromium.screenshot(page.as_uri(), shot, WIDTH, HEIGHT)
    rgb = read_png(shot.read_bytes())[..., :3]
    assert rgb.shape[:2] == (HEIGHT, WIDTH)
    # The timelines are drawn: the legs' and the arms' peaks (a dot of radius 6 px on
    # each recording's timeline) in their own colours, used nowhere else.
    for colour in (LEGS_TEAL, ARMS_AMBER):
        assert (rgb == colour).all(axis=2).sum() > 2 * 60

    found = elements(chromium.dump_dom(page.as_uri())[0])
    # Side by side: every mean of each recording, and their difference, as the result has it.
    cells = {
        (e.attrs["data-role"], e.attrs["data-quantity"]): e.attrs["data-value"]
        for e in _in(found, "rowing-summary")
        if e.tag == "td" and "data-value" in e.attrs
    }
    expected = {}
    for quantity in ("stroke_rate_spm", "drive_recovery_ratio", "drive_s", "recovery_s",
                     "stroke_length_mm", "handle_peak_speed_m_s"):  # fmt: skip
        for role in ("reference", "candidate"):
            expected[(role, quantity)] = data_number(getattr(getattr(rowing, role), quantity).mean)
        expected[("difference", quantity)] = data_number(getattr(rowing.difference, quantity))
    assert cells == expected
    # The printed stroke rates are the result's, to 2 decimals.
    printed = {
        e.attrs["data-role"]: e.text
        for e in _in(found, "rowing-summary")
        if e.tag == "td" and e.attrs.get("data-quantity") == "stroke_rate_spm"
        and "data-value" in e.attrs
    }  # fmt: skip
    assert printed["reference"] == f"{rowing.reference.stroke_rate_spm.mean:.2f}"
    assert printed["candidate"] == f"{rowing.candidate.stroke_rate_spm.mean:.2f}"

    # The sequence: one timeline per recording, each part's peak where the result puts it.
    peaks = {
        (e.attrs["data-role"], e.attrs["data-part"]): e.attrs["data-pct"]
        for e in _in(found, "rowing-sequence")
        if e.tag == "circle"
    }
    assert peaks == {
        (role, part): data_number(getattr(getattr(rowing, role).sequence, f"{part}_pct"))
        for role in ("reference", "candidate")
        for part in ("legs", "trunk", "arms")
    }
    # The late arms are drawn later along the drive than the reference's.
    x = {
        (e.attrs["data-role"], e.attrs["data-part"]): float(e.attrs["cx"])
        for e in _in(found, "rowing-sequence")
        if e.tag == "circle"
    }
    assert x[("candidate", "arms")] > x[("reference", "arms")]

    # Consistency: the coefficients of variation, and each stroke drawn from the curves.
    cvs = {
        (e.attrs["data-role"], e.attrs["data-quantity"]): e.attrs["data-value"]
        for e in _in(found, "rowing-consistency")
        if e.tag == "td"
    }
    assert cvs == {
        (role, key): data_number(getattr(getattr(rowing, role).consistency, key))
        for role in ("reference", "candidate")
        for key in ("stroke_length_cv", "drive_s_cv")
    }
    lines = [e for e in _in(found, "rowing-strokes") if e.tag == "polyline"]
    drawn = {(e.attrs["data-role"], e.attrs["data-quantity"]): point_count(e) for e in lines}
    for role in ("reference", "candidate"):
        strokes = getattr(rowing, role).strokes
        table = analysis.curves.strokes(role)
        assert table is not None and len(table["length_mm"]) == strokes
        assert drawn[(role, "length_mm")] == drawn[(role, "drive_s")] == strokes
        assert float(np.mean(table["length_mm"])) == pytest.approx(
            getattr(rowing, role).stroke_length_mm.mean, rel=1e-9
        )
