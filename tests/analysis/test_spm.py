"""SPM over cycles: spm1d's own numbers, per marker, on real and synthetic cycles."""

from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import spm1d

from services.analysis.cycles import cycles_from_marker, normalise_cycles
from services.analysis.decomposition import decompose_cycles
from services.analysis.spm import MarkerSpm, SpmInference, spm_compare, threshold, warm_up
from services.synth import LateArms, synth_rowing
from tests.analysis.halves import Half, hann_bump, treadmill_halves

TOL = {"rel": 1e-9, "abs": 1e-12}
TRUNK = "C7"
# The markers these tests compare (all 62 take ~3 s of CPU per comparison): the
# trunk, the pelvis, a knee, and feet, where the halves differ most.
CHOSEN = ("C7", "T10", "XIPH", "JN", "LASIS", "LHEE", "RMT2", "LMM", "RLEK")


@pytest.fixture(scope="module")
def halves() -> tuple[Half, Half]:
    return treadmill_halves()


def _columns(half: Half) -> list[int]:
    return [half.recording.labels.index(label) for label in CHOSEN]


@pytest.fixture(scope="module")
def stacks(halves: tuple[Half, Half]) -> tuple[np.ndarray, np.ndarray]:
    """The chosen markers' cycles, ``(cycles, 101, markers, 3)``, of each half."""
    reference, candidate = halves
    return reference.stack()[:, :, _columns(reference)], candidate.stack()[
        :, :, _columns(candidate)
    ]


@pytest.fixture(scope="module")
def bumped(halves: tuple[Half, Half]) -> np.ndarray:
    """The candidate's cycles with a 15 mm Hann bump on C7's vertical over 40-60 %."""
    _, candidate = halves
    column = candidate.recording.labels.index(TRUNK)
    positions = hann_bump(candidate.recording, candidate.cycles, column, 2, 15.0, 40.0, 60.0)
    return candidate.stack(positions)[:, :, _columns(candidate)]


def _tested(entry: MarkerSpm) -> SpmInference:
    assert entry.reason is None, entry.detail
    assert entry.inference is not None
    return entry.inference


def _assert_same_as_spm1d(found: SpmInference, direct: object, points: int) -> None:
    assert found.threshold == pytest.approx(direct.zstar, **TOL)  # type: ignore[attr-defined]
    clusters = direct.clusters  # type: ignore[attr-defined]
    assert len(found.clusters) == len(clusters)
    for mine, theirs in zip(found.clusters, clusters, strict=True):
        start, end = theirs.endpoints
        assert mine.start_pct == pytest.approx(100.0 * start / (points - 1), **TOL)
        assert mine.end_pct == pytest.approx(100.0 * end / (points - 1), **TOL)
        assert mine.p == pytest.approx(theirs.P, **TOL)


def test_hotellings2_figures_are_spm1d_called_directly(
    stacks: tuple[np.ndarray, np.ndarray], bumped: np.ndarray
) -> None:
    for candidate in (stacks[1], bumped):
        result = spm_compare(stacks[0], candidate, CHOSEN)
        for m in range(len(CHOSEN)):
            direct = spm1d.stats.hotellings2(stacks[0][:, :, m], candidate[:, :, m]).inference(0.05)
            found = _tested(result.markers[m])
            _assert_same_as_spm1d(found, direct, 101)
            assert found.max_statistic == pytest.approx(float(direct.z.max()), **TOL)
            np.testing.assert_allclose(result.curves[m], direct.z, rtol=1e-9, atol=1e-12)
    # Cluster figures were compared too: the unperturbed halves differ at a foot.
    assert _tested(result.markers[CHOSEN.index("LHEE")]).clusters


def test_ttest2_per_axis_figures_are_spm1d_called_directly(
    stacks: tuple[np.ndarray, np.ndarray], bumped: np.ndarray
) -> None:
    m = CHOSEN.index(TRUNK)
    result = spm_compare(
        stacks[0][:, :, m : m + 1], bumped[:, :, m : m + 1], (TRUNK,), alpha=0.01, test="ttest2"
    )
    entry = result.markers[0]
    assert entry.inference is None and entry.per_axis is not None
    for a, axis in enumerate("xyz"):
        # Candidate first: t > 0 where the candidate lies above the reference.
        direct = spm1d.stats.ttest2(bumped[:, :, m, a], stacks[0][:, :, m, a]).inference(
            0.01, two_tailed=True
        )
        found = entry.per_axis[axis]
        _assert_same_as_spm1d(found, direct, 101)
        assert found.max_statistic == pytest.approx(float(np.abs(direct.z).max()), **TOL)
        assert [c.sign for c in found.clusters] == [c.csign for c in direct.clusters]
        np.testing.assert_allclose(result.curves[0, :, a], direct.z, rtol=1e-9, atol=1e-12)
    # The bump raises the vertical: a positive cluster on z.
    assert [c.sign for c in entry.per_axis["z"].clusters] == [1]


def test_a_bump_on_a_trunk_marker_is_found_where_it_was_put(
    stacks: tuple[np.ndarray, np.ndarray], bumped: np.ndarray
) -> None:
    m = CHOSEN.index(TRUNK)
    assert len(stacks[0]) >= 4 and len(stacks[1]) >= 4
    before = spm_compare(stacks[0], stacks[1], CHOSEN)
    after = spm_compare(stacks[0], bumped, CHOSEN)
    assert _tested(before.markers[m]).clusters == ()
    clusters = _tested(after.markers[m]).clusters
    assert clusters
    for cluster in clusters:
        assert cluster.start_pct < 60.0 and cluster.end_pct > 40.0  # overlaps 40-60 %
        assert cluster.start_pct >= 30.0 and cluster.end_pct <= 70.0  # lies inside 30-70 %
        assert 0.0 <= cluster.p < 0.05
    summary = json.loads(json.dumps(after.to_dict()))
    assert summary["test"] == "hotellings2" and summary["corrected_across_markers"] is False
    assert summary["markers"][m]["clusters"][0]["start_pct"] == clusters[0].start_pct
    # Each marker is tested on its own: the bump changes no other marker's figures.
    for other in range(len(CHOSEN)):
        if other != m:
            assert after.markers[other] == before.markers[other]


def test_a_cycle_missing_a_sample_is_left_out_of_that_marker_and_counted(
    stacks: tuple[np.ndarray, np.ndarray],
) -> None:
    m, other = CHOSEN.index("XIPH"), CHOSEN.index(TRUNK)
    candidate = stacks[1].copy()
    candidate[0, 37, m] = np.nan
    result = spm_compare(stacks[0][:, :, :3], candidate[:, :, :3], CHOSEN[:3])
    entry = result.markers[m]
    assert (entry.reference_cycles, entry.candidate_cycles) == (len(stacks[0]), len(candidate) - 1)
    assert (entry.reference_cycles_left_out, entry.candidate_cycles_left_out) == (0, 1)
    direct = spm1d.stats.hotellings2(stacks[0][:, :, m], candidate[1:, :, m]).inference(0.05)
    _assert_same_as_spm1d(_tested(entry), direct, 101)
    assert result.markers[other].candidate_cycles == len(candidate)


def test_two_cycles_against_two_is_a_reason_not_an_exception(
    stacks: tuple[np.ndarray, np.ndarray],
) -> None:
    reference, candidate = stacks[0][:2, :, :3], stacks[1][:2, :, :3]
    # What spm1d itself does with 2 vs 2 in 3D (the pooled covariance is singular).
    with pytest.raises((ZeroDivisionError, np.linalg.LinAlgError)):
        spm1d.stats.hotellings2(reference[:, :, 0], candidate[:, :, 0]).inference(0.05)
    result = spm_compare(reference, candidate, ("a", "b", "c"))
    assert all(e.reason == "too_few_cycles" for e in result.markers)
    assert np.isnan(result.curves).all()
    one = spm_compare(stacks[0][:1, :, :1], stacks[1][:, :, :1], ("a",), test="ttest2")
    assert one.markers[0].reason == "too_few_cycles"
    assert one.to_dict()["markers"][0]["reason"] == "too_few_cycles"


def test_identical_cycles_are_degenerate_not_an_exception(
    stacks: tuple[np.ndarray, np.ndarray],
) -> None:
    reference = np.repeat(stacks[0][:1, :, :1], 4, axis=0)
    candidate = np.repeat(stacks[1][:1, :, :1], 4, axis=0)
    with pytest.raises(np.linalg.LinAlgError):
        spm1d.stats.hotellings2(reference[:, :, 0], candidate[:, :, 0]).inference(0.05)
    for test in ("hotellings2", "ttest2"):
        entry = spm_compare(reference, candidate, ("a",), test=test).markers[0]  # type: ignore[arg-type]
        reasons = (
            [entry.reason]
            if entry.per_axis is None
            else [e.reason for e in entry.per_axis.values()]
        )
        assert reasons and all(r == "degenerate" for r in reasons)


def _synth_cycles(perturbation: LateArms | None) -> tuple[np.ndarray, tuple[str, ...]]:
    synth = synth_rowing(
        variability=0.03, perturbations=[] if perturbation is None else [perturbation]
    )
    recording = synth.as_recording()
    # Catch to catch: the handle nearest the flywheel, the minima along -x.
    detection = cycles_from_marker(recording, "HANDLE", "-x")
    return normalise_cycles(recording.positions_mm, detection.cycles), synth.labels


def test_late_arms_show_in_the_drive_at_the_hands_and_later() -> None:
    reference, labels = _synth_cycles(None)
    candidate, _ = _synth_cycles(LateArms(0.3))
    result = spm_compare(reference, candidate, labels)
    decomposition = decompose_cycles(reference, candidate, labels)
    for label in ("HANDLE", "LWRI", "RWRI"):
        m = labels.index(label)
        entry = result.markers[m]
        # The synthetic rower moves in the sagittal plane: y is left out, x and z tested.
        assert entry.axes == ("x", "z")
        direct = spm1d.stats.hotellings2(reference[:, :, m, ::2], candidate[:, :, m, ::2])
        _assert_same_as_spm1d(_tested(entry), direct.inference(0.05), 101)
        clusters = _tested(entry).clusters
        assert clusters and all(c.end_pct <= 100.0 / 3.0 for c in clusters)  # in the drive
        timing = decomposition.markers[m].timing
        assert timing is not None and timing > 0.0
    # The shoulders do not move differently: no cluster there.
    assert _tested(result.markers[labels.index("LSHO")]).clusters == ()
    # A still marker, and one moving along one axis only, are reasons, not errors.
    assert result.markers[labels.index("LANK")].reason == "no_variation"
    assert result.markers[labels.index("SEAT")].reason == "too_few_axes"


@pytest.mark.parametrize("fwhm", [2.5, 6.0, 12.0, 30.0, 90.0])
def test_the_threshold_is_spm1d_s_over_degrees_of_freedom_and_smoothness(fwhm: float) -> None:
    nodes = 101
    resels = (1, (nodes - 1) / fwhm)
    for p, m in ((3, 3), (3, 8), (2, 18), (3, 40)):
        raw = SimpleNamespace(STAT="T2", df=(float(p), float(m)), resels=resels, Q=nodes)
        for alpha in (0.05, 0.01):
            theirs = spm1d.rft1d.T2.isf_resels(alpha, (p, m), resels, withBonf=True, nNodes=nodes)
            assert threshold(raw, alpha) == pytest.approx(theirs, **TOL)
    for v in (2.0, 7.3, 18.0, 60.0):
        raw = SimpleNamespace(STAT="T", df=(1, v), resels=resels, Q=nodes)
        theirs = spm1d.rft1d.t.isf_resels(0.025, v, resels, withBonf=True, nNodes=nodes)
        assert threshold(raw, 0.025) == pytest.approx(theirs, **TOL)


def test_bad_arguments_are_value_errors(stacks: tuple[np.ndarray, np.ndarray]) -> None:
    labels = CHOSEN
    with pytest.raises(ValueError, match="alpha"):
        spm_compare(stacks[0], stacks[1], labels, alpha=1.5)
    with pytest.raises(ValueError, match="test must be"):
        spm_compare(stacks[0], stacks[1], labels, test="anova1")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="share points and markers"):
        spm_compare(stacks[0], stacks[1][:, :50], labels)
    with pytest.raises(ValueError, match="labels"):
        spm_compare(stacks[0], stacks[1], labels[:-1])


def test_spm1d_and_matplotlib_are_imported_on_first_use_not_with_the_module() -> None:
    # The API process imports the pipeline; it must not pay for matplotlib.
    code = (
        "import sys, services.analysis.spm as spm\n"
        "assert 'spm1d' not in sys.modules and 'matplotlib' not in sys.modules\n"
        "spm.warm_up()\n"
        "assert 'spm1d' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    assert warm_up() >= 0.0
