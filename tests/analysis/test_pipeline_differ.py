"""Where and how two movements differ, through ``analyse``: the result's spm, difference and
progression on real files (issue 14's must-shows, on the wired path).

The numerics have their own tests (test_spm.py, test_decomposition.py,
test_progression.py); these check that the pipeline hands them each recording's
own cycles and serves what they return: every figure is checked against spm1d
called here on cycles cut here, or against what the test put into the candidate.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import spm1d

from services.analysis.cycles import normalise_cycles
from services.analysis.pipeline import analyse, analyse_with_curves
from services.analysis.progression import DOMINANCE_SHARE
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.indicators.matching import pair_markers
from services.options import parse_options
from services.synth import LateArms, synth_rowing
from services.synth.perturb import parse_perturbation
from tests.analysis.halves import OFFSET_MM, Half, delayed, hann_bump, scaled, treadmill_halves
from tests.conftest import CORPUS, REPO

TOL = {"rel": 1e-9, "abs": 1e-12}
TRUNK = "C7"
EVENTS = {"cycles": {"mode": "events"}}
WALKING = CORPUS / "c3dio/tests/c3d_org_samples/sample_26"


@pytest.fixture(scope="module")
def halves() -> tuple[Half, Half]:
    return treadmill_halves()


def _with(recording: Recording, positions: np.ndarray) -> Recording:
    return dataclasses.replace(recording, positions_mm=positions)


def _run(reference: Recording, candidate: Recording, **options: Any) -> dict[str, Any]:
    return analyse(reference, candidate, parse_options(options)).to_dict()


def _own_cycles(half: Half, labels: list[str], positions: np.ndarray | None = None) -> np.ndarray:
    """``(cycles, 101, markers, 3)`` of the half's cycles, cut here from its own events."""
    columns = [half.recording.labels.index(label) for label in labels]
    source = half.recording.positions_mm if positions is None else positions
    return normalise_cycles(source[:, columns], half.cycles)


def _labels(result: dict[str, Any]) -> list[str]:
    return [m["label"] for m in result["per_marker"]]


def _assert_clusters_are_spm1d(found: list[dict[str, Any]], direct: Any) -> None:
    assert len(found) == len(direct.clusters)
    for mine, theirs in zip(found, direct.clusters, strict=True):
        start, end = theirs.endpoints
        assert mine["start_pct"] == pytest.approx(start, **TOL)  # 101 points: node = %
        assert mine["end_pct"] == pytest.approx(end, **TOL)
        assert mine["p"] == pytest.approx(theirs.P, **TOL)


def test_the_results_spm_figures_are_spm1d_on_each_recordings_own_cycles(
    halves: tuple[Half, Half],
) -> None:
    reference, candidate = halves
    bumped = _bumped(candidate)
    result = _run(reference.recording, _with(candidate.recording, bumped), **EVENTS, spm={})
    labels = _labels(result)
    ref_cycles = _own_cycles(reference, labels)
    cand_cycles = _own_cycles(candidate, labels, bumped)
    spm = result["spm"]
    assert (spm["alpha"], spm["test"], spm["points"]) == (0.05, "hotellings2", 101)
    assert spm["corrected_across_markers"] is False
    assert [m["label"] for m in spm["markers"]] == labels
    clustered = 0
    for m, entry in enumerate(spm["markers"]):
        assert entry["cycles"] == {
            "reference": len(ref_cycles),
            "candidate": len(cand_cycles),
            "reference_left_out": 0,
            "candidate_left_out": 0,
        }
        direct = spm1d.stats.hotellings2(ref_cycles[:, :, m], cand_cycles[:, :, m]).inference(0.05)
        assert entry["threshold"] == pytest.approx(direct.zstar, **TOL)
        assert entry["max_statistic"] == pytest.approx(float(direct.z.max()), **TOL)
        _assert_clusters_are_spm1d(entry["clusters"], direct)
        clustered += bool(entry["clusters"])
    assert clustered >= 2  # the clusters' figures were compared, not only empty lists


def test_the_results_ttest2_figures_are_spm1d_per_axis_and_the_curves_hold_t(
    halves: tuple[Half, Half],
) -> None:
    reference, candidate = halves
    bumped = _bumped(candidate)
    analysed = analyse_with_curves(
        reference.recording,
        _with(candidate.recording, bumped),
        parse_options({**EVENTS, "spm": {"alpha": 0.01, "test": "ttest2"}}),
    )
    result = analysed.result.to_dict()
    labels = _labels(result)
    m = labels.index(TRUNK)
    ref_cycles = _own_cycles(reference, [TRUNK])[:, :, 0]
    cand_cycles = _own_cycles(candidate, [TRUNK], bumped)[:, :, 0]
    entry = result["spm"]["markers"][m]
    assert set(entry) == {"label", "cycles", "axes", "per_axis"}
    assert analysed.curves is not None and analysed.curves.spm_statistic is not None
    assert analysed.curves.spm_statistic.shape == (len(labels), 101, 3)
    for a, axis in enumerate("xyz"):
        # Candidate first: t > 0 where the candidate lies above the reference.
        direct = spm1d.stats.ttest2(cand_cycles[:, :, a], ref_cycles[:, :, a]).inference(
            0.01, two_tailed=True
        )
        found = entry["per_axis"][axis]
        assert found["threshold"] == pytest.approx(direct.zstar, **TOL)
        assert found["max_statistic"] == pytest.approx(float(np.abs(direct.z).max()), **TOL)
        _assert_clusters_are_spm1d(found["clusters"], direct)
        assert [c["sign"] for c in found["clusters"]] == [c.csign for c in direct.clusters]
        # float32 in the curves blob.
        np.testing.assert_allclose(
            analysed.curves.spm_statistic[m, :, a], direct.z, rtol=1e-5, atol=1e-5
        )
    assert [c["sign"] for c in entry["per_axis"]["z"]["clusters"]] == [1]  # the bump is up


def _bumped(candidate: Half) -> np.ndarray:
    """The candidate's positions with a 15 mm Hann bump on C7's vertical over 40-60 % of
    every cycle."""
    column = candidate.recording.labels.index(TRUNK)
    return hann_bump(candidate.recording, candidate.cycles, column, 2, 15.0, 40.0, 60.0)


def test_a_bump_on_a_trunk_marker_is_a_cluster_where_it_was_put(
    halves: tuple[Half, Half], report: Callable[[str], None]
) -> None:
    reference, candidate = halves
    plain = _run(reference.recording, candidate.recording, **EVENTS, spm={})
    bumped = _run(
        reference.recording, _with(candidate.recording, _bumped(candidate)), **EVENTS, spm={}
    )
    labels = _labels(plain)
    m = labels.index(TRUNK)
    assert plain["spm"]["markers"][m]["clusters"] == []
    clusters = bumped["spm"]["markers"][m]["clusters"]
    assert clusters
    for cluster in clusters:
        assert cluster["start_pct"] < 60.0 and cluster["end_pct"] > 40.0  # overlaps 40-60 %
        assert cluster["start_pct"] >= 30.0 and cluster["end_pct"] <= 70.0  # inside 30-70 %
    others = [
        e["label"] for e in plain["spm"]["markers"] if e.get("clusters") and e["label"] != TRUNK
    ]
    report(
        f"spm, treadmill halves without the bump: {len(others)} of {len(labels) - 1} other "
        f"markers get a cluster ({', '.join(others)}); with it, {TRUNK} "
        + ", ".join(f"{c['start_pct']:.1f}-{c['end_pct']:.1f} % (p {c['p']:.2g})" for c in clusters)
    )


def test_the_results_difference_recovers_an_offset_a_gain_and_a_delay(
    halves: tuple[Half, Half],
) -> None:
    reference, candidate = halves
    positions = candidate.recording.positions_mm
    delay = 0.05 * float(np.mean([c.end - c.start for c in candidate.cycles]))

    def difference(moved: np.ndarray) -> dict[str, Any]:
        # Every result with cycles carries it: no option asks for it.
        found: dict[str, Any] = _run(
            reference.recording, _with(candidate.recording, moved), **EVENTS
        )["difference"]
        assert found["timing_unit"] == "pct_cycle"
        return found

    before = difference(positions)
    offset = difference(positions + OFFSET_MM)
    gain = difference(scaled(positions, 1.2))
    late = difference(delayed(positions, delay))
    every = difference(delayed(scaled(positions, 1.2), delay) + OFFSET_MM)
    shapes = []
    for m, entry in enumerate(before["per_marker"]):
        np.testing.assert_allclose(
            np.subtract(offset["per_marker"][m]["offset_mm"], entry["offset_mm"]),
            OFFSET_MM,
            atol=0.1,
        )
        np.testing.assert_allclose(
            np.divide(gain["per_marker"][m]["gain"], entry["gain"]), 1.2, atol=0.02
        )
        assert late["per_marker"][m]["timing"] - entry["timing"] == pytest.approx(5.0, abs=1.0)
        shapes.append((entry["shape_rmse_mm"], every["per_marker"][m]["shape_rmse_mm"]))
    for plain_shape, all_three in shapes:
        assert all_three == pytest.approx(plain_shape, rel=0.10)
    # The pooled figures are the means over the markers (the RMS for the shape).
    np.testing.assert_allclose(
        before["pooled"]["offset_mm"],
        np.mean([e["offset_mm"] for e in before["per_marker"]], axis=0),
        rtol=1e-9,
    )
    assert before["pooled"]["shape_rmse_mm"] == pytest.approx(
        float(np.sqrt(np.mean(np.square([s for s, _ in shapes])))), rel=1e-9
    )


def test_difference_without_cycles_gives_each_markers_lag_in_seconds(
    halves: tuple[Half, Half],
) -> None:
    reference, _ = halves
    recording = reference.recording
    frames = 7
    later = _with(
        recording,
        np.concatenate(
            [recording.positions_mm[:frames] * np.nan, recording.positions_mm[:-frames]]
        ),
    )
    assert _run(recording, later)["difference"] is None  # without cycles: on request only
    found = _run(recording, later, difference=True)["difference"]
    assert found["timing_unit"] == "s"
    for entry in found["per_marker"]:
        assert entry["timing"] == pytest.approx(frames / recording.rate_hz, abs=1e-9)
        np.testing.assert_allclose(entry["gain"], 1.0, atol=0.05)
    assert found["pooled"]["timing"] == pytest.approx(frames / recording.rate_hz, abs=1e-9)


def test_late_arms_are_clusters_in_the_drive_at_the_hands_and_a_later_timing() -> None:
    # `c3dsim synth --variability 0.03 [--perturb late-arms:0.3]`, the CLI's defaults.
    late_arms = parse_perturbation("late-arms:0.3")
    assert late_arms == LateArms(0.3)
    reference = synth_rowing(variability=0.03).as_recording()
    candidate = synth_rowing(variability=0.03, perturbations=[late_arms]).as_recording()
    strokes = {"cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"}}
    result = _run(reference, candidate, **strokes, spm={})
    labels = _labels(result)
    for label in ("HANDLE", "LWRI", "RWRI"):
        m = labels.index(label)
        entry = result["spm"]["markers"][m]
        assert entry["axes"] == ["x", "z"]  # the synthetic rower moves in the sagittal plane
        clusters = entry["clusters"]
        assert clusters and all(c["end_pct"] <= 100.0 / 3.0 for c in clusters), clusters
        assert result["difference"]["per_marker"][m]["timing"] > 0.0
    assert result["spm"]["markers"][labels.index("LSHO")]["clusters"] == []


def test_a_marker_missing_from_most_cycles_gets_a_reason_and_its_count(
    halves: tuple[Half, Half],
) -> None:
    reference, candidate = halves
    positions = candidate.recording.positions_mm.copy()
    column = candidate.recording.labels.index(TRUNK)
    # A gap in every candidate cycle but the last: one whole cycle is left for the test.
    for cycle in candidate.cycles[:-1]:
        positions[(cycle.start + cycle.end) // 2, column] = np.nan
    result = _run(reference.recording, _with(candidate.recording, positions), **EVENTS, spm={})
    entry = result["spm"]["markers"][_labels(result).index(TRUNK)]
    assert entry["reason"] == "too_few_cycles" and "1 candidate" in entry["detail"]
    assert entry["cycles"]["candidate"] == 1
    assert entry["cycles"]["candidate_left_out"] == len(candidate.cycles) - 1
    assert set(entry) == {"label", "cycles", "axes", "reason", "detail"}


def _share(positions: np.ndarray) -> float:
    """1 - sum var(x - centroid path) / sum var(x), per channel over its present frames."""
    centroid = np.nanmean(positions, axis=1, keepdims=True)
    return float(
        1.0
        - np.nansum(np.nanvar(positions - centroid, axis=0))
        / np.nansum(np.nanvar(positions, axis=0))
    )


@pytest.mark.parametrize(
    ("first", "second"),
    [("Walking_Hybrid_1_4", "Walking_Hybrid_1_5"), ("Walking_Hybrid_1_3", "Walking_Hybrid_1_4")],
)
def test_the_progression_warning_fires_on_overground_walks(first: str, second: str) -> None:
    reference = load_recording(WALKING / f"{first}.c3d")
    candidate = load_recording(WALKING / f"{second}.c3d")
    pairs = pair_markers(reference, candidate)
    n = min(reference.frames, candidate.frames)
    for options in ({}, {"cycles": {"mode": "whole"}}):
        result = _run(reference, candidate, **options)
        found = result["progression"]
        assert found["dominates"] is True and found["threshold"] == DOMINANCE_SHARE
        if not options:  # the paper's frames: the shares of what it correlates
            ref_share = _share(reference.positions_mm[:n, pairs.reference_columns])
            assert found["reference_share"] == pytest.approx(ref_share, rel=1e-9)
            cand_share = _share(candidate.positions_mm[:n, pairs.candidate_columns])
            assert found["candidate_share"] == pytest.approx(cand_share, rel=1e-9)
        warned = [w for w in result["warnings"] if "common translation" in w]
        assert len(warned) == 1
        assert '"space": {"mode": "translation", "translation": "centroid_path"}' in warned[0]
    # The remedy it names takes the path out of what r correlates, and so the warning.
    remedy = {"space": {"mode": "translation", "translation": "centroid_path"}}
    removed = _run(reference, candidate, **remedy)
    assert removed["progression"]["dominates"] is False
    assert not any("common translation" in w for w in removed["warnings"])
    assert removed["indicators"]["pearson"] < result["indicators"]["pearson"]


def test_the_progression_warning_stays_quiet_on_the_treadmill_halves(
    halves: tuple[Half, Half],
) -> None:
    reference, candidate = halves
    for options in ({}, EVENTS):
        result = _run(reference.recording, candidate.recording, **options)
        found = result["progression"]
        assert found["dominates"] is False and found["reference_share"] < 0.1
        assert not any("common translation" in w for w in result["warnings"])


def test_the_api_and_a_comparison_without_spm_never_import_spm1d() -> None:
    # The API process and `c3dsim compare` without spm must not pay for matplotlib.
    sample = CORPUS / "kineticstoolkit/data/c3d_test_suite/Sample01"
    files = [str(sample / "Eb015pi.c3d"), str(sample / "Eb015vr.c3d")]
    code = (
        "import contextlib, io, sys\n"
        "from api.app import create_app\n"
        "from services.settings import Settings\n"
        "create_app(Settings())\n"
        "import cli\n"
        f"options = {json.dumps(json.dumps({'cycles': {'mode': 'auto'}}))}\n"
        f"args = ['compare', *{files!r}, '--options', options]\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    assert cli.main(args) == 0\n"
        "assert 'spm1d' not in sys.modules and 'matplotlib' not in sys.modules, 'imported'\n"
        "import services.analysis.pipeline\n"
        "assert 'spm1d' not in sys.modules\n"
    )
    program = "if __name__ == '__main__':\n" + "".join(
        f"    {line}\n" for line in code.splitlines()
    )
    done = subprocess.run(
        [sys.executable, "-c", program], cwd=REPO, capture_output=True, text=True, timeout=180
    )
    assert done.returncode == 0, done.stderr[-2000:]
