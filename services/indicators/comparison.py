"""``compare``: the paper's similarity indicators for a reference and a candidate recording.

Definitions (X the reference, Y the candidate, coordinates in mm):

* markers pair up by equal ``match_keys``; frames pair up index by index from
  the first, over n = min(frames of X, frames of Y);
* a (frame, marker) sample counts only where its three coordinates are finite
  in both recordings;
* MSE = Σ (x - y)² / (3 x counted samples), summed over counted samples and
  the 3 axes; RMSE = sqrt(MSE);
* pooled Pearson r = Σ (x - m_x)(y - m_y) / sqrt(Σ (x - m_x)² Σ (y - m_y)²),
  where m_x, m_y are the means of one marker and axis over that marker's
  counted frames, and every sum runs over every counted sample, marker and axis;
* coverage = counted samples / (n x matched markers).
"""

from __future__ import annotations

import math

from services.c3d.recording import Recording
from services.indicators.breakdown import breakdown
from services.indicators.errors import NoOverlappingSamples
from services.indicators.kernel import marker_sums
from services.indicators.matching import pair_markers, quoted_labels
from services.indicators.result import ComparisonResult, RecordingFacts

LOW_COVERAGE = 0.5  # below this share of counted samples, the result says so


def compare(reference: Recording, candidate: Recording) -> ComparisonResult:
    """Compare ``candidate`` with ``reference`` (see the module docstring for the formulas).

    Raises ``NoCommonMarkers`` when no marker label is shared and
    ``NoOverlappingSamples`` when shared markers are never present in the same
    frame of both (both are ``NothingToCompare``). ``ValueError`` means a
    malformed ``Recording`` (shapes disagreeing with the labels).
    """
    _check_shape(reference, "reference")
    _check_shape(candidate, "candidate")
    pairs = pair_markers(reference, candidate)
    n = min(reference.frames, candidate.frames)
    sums = marker_sums(
        reference.positions_mm,
        candidate.positions_mm,
        pairs.reference_columns,
        pairs.candidate_columns,
        n,
    )
    samples = int(sums.counts.sum())
    if samples == 0:
        raise NoOverlappingSamples(
            no_overlap_message(reference.frames, candidate.frames, pairs.labels, n)
        )
    found = breakdown(sums, pairs.labels)
    coverage = samples / (n * pairs.count)
    absent = [p.label for p in found.per_marker if p.frames == 0]
    return ComparisonResult(
        pearson=found.pearson,
        mse_mm2=found.mse_mm2,
        rmse_mm=found.rmse_mm,
        frames_compared=n,
        markers_compared=pairs.count,
        samples_compared=samples,
        coverage=coverage,
        per_axis=found.per_axis,
        per_marker=found.per_marker,
        undefined=found.undefined,
        unmatched_reference=pairs.unmatched_reference,
        unmatched_candidate=pairs.unmatched_candidate,
        set_aside_reference=reference.set_aside,
        set_aside_candidate=candidate.set_aside,
        reference=_facts(reference),
        candidate=_facts(candidate),
        warnings=_warnings(reference, candidate, coverage, absent),
    )


def _check_shape(recording: Recording, role: str) -> None:
    shape = recording.positions_mm.shape
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"the {role}'s positions_mm has shape {shape}, not (frames, markers, 3)")
    if not shape[1] == len(recording.labels) == len(recording.match_keys):
        raise ValueError(
            f"the {role} has {shape[1]} marker columns but {len(recording.labels)} labels "
            f"and {len(recording.match_keys)} match keys"
        )


def _facts(recording: Recording) -> RecordingFacts:
    rate = float(recording.rate_hz)
    return RecordingFacts(
        frames=recording.frames,
        rate_hz=rate if math.isfinite(rate) else None,
        markers=recording.markers,
    )


def _warnings(
    reference: Recording, candidate: Recording, coverage: float, absent: list[str]
) -> tuple[str, ...]:
    found = reading_warnings(reference, candidate) + frame_warnings(reference, candidate)
    return tuple(found + coverage_warnings(coverage, absent))


def reading_warnings(reference: Recording, candidate: Recording) -> list[str]:
    """What was assumed while reading either file: it bears on the numbers too."""
    found = [f"reference: {w}" for w in reference.warnings]
    return found + [f"candidate: {w}" for w in candidate.warnings]


def frame_warnings(reference: Recording, candidate: Recording) -> list[str]:
    """Frames paired index by index at different rates, or frames left over."""
    found = []
    ref_rate, cand_rate = float(reference.rate_hz), float(candidate.rate_hz)
    if not math.isclose(ref_rate, cand_rate, rel_tol=1e-6):
        found.append(
            f"The point rates differ (reference {ref_rate:g} Hz, candidate {cand_rate:g} Hz): "
            "frames are compared index by index, not at equal times."
        )
    if reference.frames != candidate.frames:
        longer = "reference" if reference.frames > candidate.frames else "candidate"
        dropped = abs(reference.frames - candidate.frames)
        found.append(
            f"The reference has {reference.frames} frames and the candidate {candidate.frames}: "
            f"the last {dropped} frames of the {longer} were not compared."
        )
    return found


def coverage_warnings(coverage: float, absent: list[str]) -> list[str]:
    """Few samples present in both, or shared markers never present together."""
    found = []
    if coverage < LOW_COVERAGE:
        found.append(
            f"Only {coverage:.0%} of the (frame, marker) samples are present in both "
            "recordings; the indicators rest on the rest."
        )
    if absent:
        found.append(
            f"{len(absent)} shared marker(s) never present in the same frame of both recordings, "
            f"so in no indicator: {', '.join(absent)}."
        )
    return found


def no_overlap_message(
    reference_frames: int, candidate_frames: int, labels: tuple[str, ...], n: int
) -> str:
    """Why ``NoOverlappingSamples``: no frame at all, or no sample present in both."""
    if n == 0:
        empty = "reference" if reference_frames == 0 else "candidate"
        return f"Nothing to compare: the {empty} has no frames."
    return (
        f"The {len(labels)} markers the recordings share ({quoted_labels(labels)}) "
        f"are never present in the same frame of both: over the {n} frames compared, "
        "every sample is missing from one recording or the other."
    )
