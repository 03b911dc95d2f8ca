"""The warning that the common translation, not the movement, makes the pooled r."""

from __future__ import annotations

import numpy as np
import pytest

from services.analysis.progression import (
    DOMINANCE_SHARE,
    progression,
    translation_share,
)
from services.c3d.load import load_recording
from services.indicators.matching import pair_markers
from tests.analysis.halves import treadmill_halves
from tests.conftest import CORPUS

WALKING = CORPUS / "c3dio/tests/c3d_org_samples/sample_26"
# The Walking_Hybrid pairs of PAIRS.tsv: overground walks of ~4 m along +x.
WALKING_PAIRS = (
    ("Walking_Hybrid_1_4", "Walking_Hybrid_1_5"),
    ("Walking_Hybrid_1_3", "Walking_Hybrid_1_4"),
)


@pytest.mark.parametrize(("first", "second"), WALKING_PAIRS)
def test_the_warning_fires_on_overground_walks(first: str, second: str) -> None:
    reference = load_recording(WALKING / f"{first}.c3d")
    candidate = load_recording(WALKING / f"{second}.c3d")
    pairs = pair_markers(reference, candidate)
    found = progression(
        reference.positions_mm[:, pairs.reference_columns],
        candidate.positions_mm[:, pairs.candidate_columns],
    )
    assert found.dominates
    assert found.reference_share is not None and found.reference_share >= DOMINANCE_SHARE
    warning = found.warning()
    assert warning is not None and "centroid_path" in warning


def test_the_warning_stays_quiet_on_a_treadmill() -> None:
    reference, candidate = treadmill_halves()
    found = progression(reference.recording.positions_mm, candidate.recording.positions_mm)
    assert not found.dominates and found.warning() is None
    assert found.reference_share is not None and found.reference_share < 0.5 * DOMINANCE_SHARE


def test_without_gaps_the_share_is_the_centroid_variance_over_the_total() -> None:
    reference, _ = treadmill_halves()
    x = reference.recording.positions_mm
    assert np.isfinite(x).all()
    # Computed another way: M * sum_a var(centroid_a) / sum_m,a var(x_ma).
    centroid = x.mean(axis=1)
    expected = x.shape[1] * centroid.var(axis=0).sum() / x.var(axis=0).sum()
    assert translation_share(x) == pytest.approx(expected, rel=1e-9)


def test_a_common_walk_added_to_a_treadmill_recording_makes_it_dominate() -> None:
    reference, _ = treadmill_halves()
    x = reference.recording.positions_mm
    before = translation_share(x)
    # 1.2 m/s forward at 100 Hz, added to every marker alike.
    walk = np.zeros((x.shape[0], 1, 3))
    walk[:, 0, 0] = 12.0 * np.arange(x.shape[0])
    after = translation_share(x + walk)
    assert before is not None and after is not None
    assert before < 0.1 < DOMINANCE_SHARE < after
    # A constant shift is no translation over time: the share does not change.
    assert translation_share(x + np.array([500.0, -200.0, 30.0])) == pytest.approx(before, rel=1e-9)
    assert translation_share(np.ones((10, 3, 3))) is None


def _nan_share(x: np.ndarray) -> float:
    """1 - sum var(x - centroid path) / sum var(x), per channel over its present frames."""
    centroid = np.nanmean(x, axis=1, keepdims=True)
    within = np.nansum(np.nanvar(x - centroid, axis=0))
    return float(1.0 - within / np.nansum(np.nanvar(x, axis=0)))


def test_a_sample_counts_only_with_its_three_coordinates_and_the_layout_changes_nothing() -> None:
    reference, _ = treadmill_halves()
    x = reference.recording.positions_mm.copy()
    x[:, :, 0] += np.linspace(0.0, 3000.0, x.shape[0])[:, None]  # a walk of 3 m
    x[40:90, 2, 1] = np.nan  # one coordinate missing: the whole sample is
    x[200:260, 5] = np.nan
    whole = x.copy()
    whole[~np.isfinite(x).all(axis=2)] = np.nan
    found = translation_share(x)
    assert found is not None
    assert found == pytest.approx(_nan_share(whole), rel=1e-9)
    # Through columns, from another layout: the same samples give the same bits.
    order = np.random.default_rng(3).permutation(x.shape[1])
    assert translation_share(x[:, order]) == translation_share(x, columns=order)
    assert translation_share(np.asfortranarray(x[:, order])) == translation_share(x, columns=order)


def test_still_markers_metres_apart_have_no_share() -> None:
    still = np.repeat(np.random.default_rng(5).uniform(-4000, 4000, (1, 8, 3)), 30, axis=0)
    still[5:12, 3] = np.nan  # the centroid jumps when a marker drops out; no marker moves
    assert translation_share(still) is None
