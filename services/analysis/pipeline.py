"""``analyse``: a comparison driven by its options, from two recordings to its typed result.

The steps, in order (each is off unless its option is set, but resampling and
setting model points aside):

0. model points (segment frames, centre of mass: ``services.analysis.model_points``)
   are set aside from each recording, unless ``markers.model_points`` is "keep";
1. windows: each recording is cut to its own ``[start_s, end_s]``;
2. resampling: the candidate is brought to the reference's rate when the two differ;
3. gap filling and low-pass filtering, of each recording separately;
   then, with ``markers.auto_map``, the markers are paired across differing
   labels (``services.analysis.marker_map``), and that map stands for
   ``markers.map`` in every later step;
4. cycles are found in each recording (on the whole recording, not only the
   markers compared), from its events or from one marker's main axis; with
   ``rowing``, the strokes are the cycles (catch to catch, along each
   recording's own drive axis: ``services.analysis.rowing``);
5. markers are paired (label map, subset), then the two are put in the same
   time: index by index (the paper), at the lag of best correlation, along a
   DTW path, or cycle by cycle, each cycle time-normalised;
6. the same space: nothing, translation or a rigid transform, fitted on
   the samples that step 5 paired (cycle by cycle with cycles: a recording
   drifts from one cycle to the next, a walkway trial by metres);
7. the indicators, the paper's and the fuller set at once
   (``services.analysis.measures``), from the one compiled kernel's sums
   (``services.indicators.kernel``): over the recordings themselves, through
   their paired columns, frame by frame; over the aligned stacks otherwise;
   then per cycle from the same call's per-cycle sums;
8. where and how the two differ (``spm``, ``decomposition``): each recording's
   own cycles, time-normalised and aligned in space as in step 6 (not the
   reference's mean cycle that step 7 pairs with each candidate cycle), tested
   by SPM (the ``spm`` option) and decomposed into offset, gain, timing and
   shape (every result with cycles; without cycles on request, ``difference``,
   from the recordings as paired in step 5, before any alignment: the timing is
   itself the lag). Whether the common translation dominates the pooled r
   (``progression``) is measured on what step 7 correlates (after step 6).

With default options every step but 0 is the identity and the result's paper
indicators, warnings and breakdowns are those of ``compare`` (the same sums)
over the markers kept, to the result's 12 significant digits; the progression
flag's warning, when the common translation dominates, comes after them. The result is a
``services.results.model.ComparisonResult``; the bulky arrays (mean cycles,
the DTW path, the SPM statistic) are ``services.results.curves.Curves`` beside it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from services.analysis import cycles as cycle_detection
from services.analysis import decomposition, measures, progression, signals, spatial, spm, timing
from services.analysis.assemble import indicator_sections, set_aside_section
from services.analysis.errors import OptionsNotApplicable
from services.analysis.marker_map import CONFIDENCE_THRESHOLD, MarkerMapping, auto_map_recordings
from services.analysis.model_points import without_model_points
from services.analysis.rowing import (
    RowingMetrics,
    rowing_difference,
    rowing_from_recording,
    stroke_cycles,
)
from services.analysis.selection import (
    Window,
    apply_window,
    find_marker,
    rescale_events,
    select_markers,
    weights_for,
)
from services.c3d.recording import Recording, SetAsidePoint
from services.indicators.comparison import (
    coverage_warnings,
    frame_warnings,
    no_overlap_message,
    reading_warnings,
)
from services.indicators.errors import NoOverlappingSamples
from services.indicators.kernel import MarkerSums, marker_sums
from services.indicators.matching import MarkerPairs, pair_markers
from services.options import ComparisonOptionsV2, CycleOptions
from services.results.curves import STROKE_COLUMNS, Curves
from services.results.document import document_json
from services.results.model import ComparisonResult, Headline
from services.results.rounding import significant, significant_one, significant_within

# paper-1: the paper's indicators only. c3dsim-2: the options-driven analysis,
# result schema 1. c3dsim-3: one kernel for every indicator, result schema 2
# (compact, reasons as codes, curves beside it), numbers to 12 digits.
# c3dsim-4: model points set aside by default (``{}`` compares fewer points of
# Vicon files with Plug-in Gait output), rowing strokes and marker auto-mapping.
# c3dsim-5: where and how the two differ (spm, difference) and the progression
# flag in every result; no number of c3dsim-4 changes.
# c3dsim-6: the progression shares from one pass about each channel's first value
# (``kernel.centroid_sums``): they may differ from c3dsim-5's by up to 1e-10, in their
# 12th digit or where c3dsim-5 stored rounding about 0 (1e-13 to 1e-10) after the
# centroid path's removal, now 0 or 1e-16; no other number changes.
ALGORITHM_VERSION: Final = "c3dsim-6"
# The default options, built once (options are frozen): building them validates and
# deep-copies every default section, on every comparison otherwise.
_PAPER_OPTIONS: Final = ComparisonOptionsV2()


class Analysis:
    """A comparison's result and its curves (None when it has none to store).

    The frame-by-frame comparison keeps its result as the document it assembled
    (``services.results.document``): ``to_json`` writes that as it is, and
    ``result`` validates it into the model on first use. So a worker that only
    stores the result never builds the model, and every other reader gets it.
    """

    __slots__ = ("_document", "_result", "curves")

    def __init__(
        self,
        curves: Curves | None,
        *,
        result: ComparisonResult | None = None,
        document: dict[str, Any] | None = None,
    ) -> None:
        if (result is None) == (document is None):
            raise ValueError("an analysis holds a result or a document, one of them")
        self.curves = curves
        self._result = result
        self._document = document

    @property
    def result(self) -> ComparisonResult:
        if self._result is None:
            assert self._document is not None
            self._result = ComparisonResult.model_validate(self._document)
        return self._result

    def to_json(self) -> bytes:
        """The result's stored JSON: the bytes ``result.to_json()`` gives."""
        if self._document is not None:
            return document_json(self._document)
        return self.result.to_json()

    def headline(self) -> Headline:
        """The result's pooled figures, read without building the model."""
        document = self._document
        if document is None:
            return self.result.headline()
        pooled = document["indicators"]
        return Headline(
            pearson=pooled["pearson"],
            mse=pooled["mse"],
            rmse=pooled["rmse"],
            coverage=document["coverage"],
            frames_compared=document["frames_compared"],
            markers_compared=document["markers_compared"],
        )


@dataclass(frozen=True, slots=True)
class _Prepared:
    recording: Recording
    window: Window
    gap_fill: signals.GapFillReport | None
    lowpass: signals.LowpassReport | None


def is_paper(options: ComparisonOptionsV2, reference: Recording, candidate: Recording) -> bool:
    """Whether these options leave the two recordings exactly as the paper compares them.

    ``markers.model_points`` is not looked at: model points are set aside (or
    kept) before this question is asked, and the paper compares what is left.
    """
    paper = _PAPER_OPTIONS
    # The default options themselves (every default comparison): no copies to compare.
    rest_default = options == paper
    if not rest_default:
        markers = options.markers.model_copy(update={"model_points": paper.markers.model_points})
        rest_default = (
            options.model_copy(update={"preprocess": paper.preprocess, "markers": markers}) == paper
        )
    no_filters = options.preprocess.fill_gaps is None and options.preprocess.lowpass is None
    same_rate = math.isclose(reference.rate_hz, candidate.rate_hz, rel_tol=1e-9)
    return rest_default and no_filters and (same_rate or not options.preprocess.resample)


def analyse(
    reference: Recording, candidate: Recording, options: ComparisonOptionsV2
) -> ComparisonResult:
    """The comparison's result (``analyse_with_curves`` without the curves)."""
    return analyse_with_curves(reference, candidate, options).result


def analyse_with_curves(
    reference: Recording, candidate: Recording, options: ComparisonOptionsV2
) -> Analysis:
    """The comparison's result and its curves.

    Raises ``NothingToCompare`` (including ``OptionsNotApplicable``,
    ``cycles.NoCycles`` and ``rowing.RowingNotApplicable``) when these
    recordings cannot be compared so.
    """
    # The result describes each recording as read (its markers, model points
    # included); what was compared is in markers_compared and set_aside.
    as_read = {"reference": _facts(reference), "candidate": _facts(candidate)}
    model_points = None
    if options.markers.model_points == "set_aside":
        reference, ref_points = _without_model_points(reference)
        candidate, cand_points = _without_model_points(candidate)
        model_points = {"reference": ref_points, "candidate": cand_points}
    if is_paper(options, reference, candidate):
        return Analysis(None, document=_paper(reference, candidate, options, model_points, as_read))

    ref = _prepare(reference, options, "reference", None)
    cand = _prepare(candidate, options, "candidate", reference.rate_hz)
    rate = ref.recording.rate_hz if options.preprocess.resample else math.nan

    notes: list[str] = []
    # ``working``: the options as the steps below apply them (the auto-map's pairs
    # as the marker map); the result keeps the options as they were given.
    working = options
    mapping = None
    if options.markers.auto_map:
        mapping = auto_map_recordings(ref.recording, cand.recording, options.markers.map)
        markers = options.markers.model_copy(update={"map": mapping.as_map()})
        working = options.model_copy(update={"markers": markers})
        notes += mapping.warnings

    detections = None
    strokes = None
    if options.rowing is not None:
        strokes = _strokes(ref.recording, cand.recording, working)
        detections = (stroke_cycles(strokes[0]), stroke_cycles(strokes[1]))
    elif options.cycles.mode != "none":
        found = _detect(ref.recording, working, options.cycles.marker)
        # The candidate follows the reference's choices, even automatic ones: a
        # side (events' context) or a heel chosen in each recording separately may
        # be the left in one and the right in the other, half a cycle apart.
        marker = found.detail.get("marker") if found.source == "marker" else None
        context = found.detail.get("context") if found.source == "events" else None
        detections = (
            found,
            _detect(
                cand.recording,
                working,
                _candidate_marker(working, marker),
                context=None if context is None else str(context),
            ),
        )
        for role, detection in zip(("reference", "candidate"), detections, strict=True):
            if "why" in detection.detail:
                notes.append(
                    f"No cycles were found in the {role} ({detection.detail['why']}); it is "
                    "compared as one movement, time-normalised from its first frame to its last."
                )
        if detections[0].source != detections[1].source:
            notes.append(
                f"The reference's cycles come from its {detections[0].source} and the "
                f"candidate's from its {detections[1].source}: their boundaries may not mark "
                "the same instant."
            )

    selection = select_markers(ref.recording, cand.recording, working.markers)
    pairs = pair_markers(selection.reference, selection.candidate)
    weights = weights_for(
        [selection.reference.match_keys[int(c)] for c in pairs.reference_columns],
        selection.weights,
    )
    ref_xyz = _columns(selection.reference.positions_mm, pairs.reference_columns)
    cand_xyz = _columns(selection.candidate.positions_mm, pairs.candidate_columns)

    path = None
    own = None
    if detections is not None:
        ref_stack, cand_stack, pairing, own = _cycle_pairs(ref_xyz, cand_xyz, detections, options)
        time_section: dict[str, Any] = {"mode": "cycles"}
    else:
        ref_aligned, cand_aligned, time_section, path = _align_time(
            ref_xyz, cand_xyz, options, rate
        )
        ref_stack, cand_stack, pairing = ref_aligned[None], cand_aligned[None], None

    ref_stack, cand_stack, space_section = _align_space(
        ref_stack, cand_stack, options, weights, per_cycle=detections is not None
    )
    # On what the pooled r correlates: after the space alignment, so that the remedy
    # the warning names (removing the centroid path) also silences it.
    progressed = progression.progression(_flat(ref_stack), _flat(cand_stack))
    sums = measures.stack_sums(ref_stack, cand_stack)
    g, f = ref_stack.shape[:2]
    fields = _indicator_fields(sums, pairs, weights, reference, candidate, g * f)
    warnings = reading_warnings(ref.recording, cand.recording)
    warnings += fields.pop("coverage_warnings")
    warnings += _warnings(ref, cand, options) + notes
    warnings += _progression_warning(progressed)

    curves = None
    cycles = None
    tested = None
    difference = None
    if detections is not None and pairing is not None and own is not None:
        cycles = _cycles_section(sums, detections, pairing, weights, ref, cand, options)
        ref_own, cand_own = _own_cycles_aligned(own, ref_stack, cand_stack, pairing, options)
        difference = decomposition.decompose_cycles(ref_own, cand_own, pairs.labels)
        if options.spm is not None:
            tested = spm.spm_compare(
                ref_own, cand_own, pairs.labels, alpha=options.spm.alpha, test=options.spm.test
            )
        curves = Curves(
            labels=pairs.labels,
            mean_cycle_reference=_nanmean(ref_stack).astype(np.float32),
            mean_cycle_candidate=_nanmean(cand_stack).astype(np.float32),
            rowing_strokes_reference=None if strokes is None else _stroke_table(strokes[0]),
            rowing_strokes_candidate=None if strokes is None else _stroke_table(strokes[1]),
            spm_statistic=None if tested is None else tested.curves.astype(np.float32),
        )
    else:
        if options.difference:
            difference = _recording_difference(ref_xyz, cand_xyz, pairs.labels, rate, options)
        if path is not None:
            curves = Curves(labels=pairs.labels, dtw_path=path.astype(np.int32))

    result = ComparisonResult.model_validate(
        {
            **fields,
            "warnings": warnings,
            "options": options,
            "preprocessing": _preprocessing(reference, candidate, ref, cand, options),
            "window": {
                "reference": ref.window.to_dict(reference.rate_hz),
                "candidate": cand.window.to_dict(candidate.rate_hz),
            },
            "alignment": {"time": time_section, "space": space_section},
            "cycles": cycles,
            "rowing": None if strokes is None else _rowing_section(*strokes),
            "spm": None if tested is None else _rounded(tested.to_dict()),
            "difference": None if difference is None else _rounded(difference.to_dict()),
            "progression": _rounded(progressed.to_dict()),
            "markers": None if mapping is None else _pairing_section(mapping),
            "model_points_set_aside": model_points,
            "curves": None if curves is None else curves.info(),
            **as_read,
        }
    )
    return Analysis(curves, result=result)


def _without_model_points(recording: Recording) -> tuple[Recording, int]:
    """The recording without its model points (listed as set aside), and how many left."""
    kept, points = without_model_points(recording)
    if not points:
        return recording, 0
    aside = tuple(SetAsidePoint(p.label, "model_point") for p in points)
    return dataclasses.replace(kept, set_aside=kept.set_aside + aside), len(points)


def _strokes(
    reference: Recording, candidate: Recording, options: ComparisonOptionsV2
) -> tuple[RowingMetrics, RowingMetrics]:
    """Each recording's strokes; the candidate's handle is the reference's, mapped."""
    assert options.rowing is not None
    handle = options.rowing.handle
    ref_strokes = rowing_from_recording(reference, handle)
    mapping = options.markers.map
    # The reference's handle as named in the options or as found by its label;
    # a candidate marker mapped to it is its handle there, else it finds its own.
    cand_handle = mapping.get(handle) if handle is not None else None
    cand_handle = cand_handle or mapping.get(ref_strokes.handle) or handle
    return ref_strokes, rowing_from_recording(candidate, cand_handle)


def _stroke_table(metrics: RowingMetrics) -> np.ndarray:
    """``(strokes, len(STROKE_COLUMNS))`` float64 of each stroke's values, NaN = not measured."""
    rows = [stroke.to_dict() for stroke in metrics.per_stroke]
    return np.array(
        [[math.nan if row[c] is None else float(row[c]) for c in STROKE_COLUMNS] for row in rows],
        dtype=np.float64,
    ).reshape(len(rows), len(STROKE_COLUMNS))


def _rowing_section(reference: RowingMetrics, candidate: RowingMetrics) -> dict[str, Any]:
    """Each side's summary (its strokes go to the curves) and candidate minus reference."""

    def side(metrics: RowingMetrics) -> Any:
        found = metrics.to_dict()
        del found["per_stroke"]
        return _rounded(found)

    return {
        "reference": side(reference),
        "candidate": side(candidate),
        "difference": _rounded(rowing_difference(reference, candidate)),
    }


def _rounded(value: Any) -> Any:
    """Floats of a JSON-ready structure to the result's 12 digits, NaN as None."""
    return significant_within(value)


def _pairing_section(mapping: MarkerMapping) -> dict[str, Any]:
    found = mapping.to_dict()
    return {
        "pairs": _rounded(found["pairs"]),
        "ambiguous": _rounded(found["ambiguous"]),
        "unpaired": {
            "reference": found["unpaired_reference"],
            "candidate": found["unpaired_candidate"],
        },
        "confidence_threshold": CONFIDENCE_THRESHOLD,
        "warnings": found["warnings"],
    }


def _paper(
    reference: Recording,
    candidate: Recording,
    options: ComparisonOptionsV2,
    model_points: dict[str, int] | None,
    as_read: dict[str, dict[str, Any]],
) -> dict[str, Any]:
    """The paper's frame-by-frame comparison, its result's document: the kernel over the
    recordings' own arrays.

    ``as_read``: the ``reference`` and ``candidate`` facts of the recordings as read.
    """
    pairs = pair_markers(reference, candidate)
    n = min(reference.frames, candidate.frames)
    sums = marker_sums(
        reference.positions_mm,
        candidate.positions_mm,
        pairs.reference_columns,
        pairs.candidate_columns,
        n,
    )
    fields = _indicator_fields(sums, pairs, None, reference, candidate, n)
    warnings = reading_warnings(reference, candidate) + frame_warnings(reference, candidate)
    warnings += fields.pop("coverage_warnings")
    progressed = progression.progression(
        reference.positions_mm,
        candidate.positions_mm,
        reference_columns=pairs.reference_columns,
        candidate_columns=pairs.candidate_columns,
        frames=n,
    )
    warnings += _progression_warning(progressed)
    # The result's document (``services.results.document``): every nested object's
    # keys in its model's order, every value in its JSON form.
    return {
        **fields,
        "warnings": warnings,
        "options": options,
        "alignment": {"time": {"mode": "none", "frames": n}, "space": {"mode": "none"}},
        "model_points_set_aside": model_points,
        "progression": _rounded(progressed.to_dict()),
        **as_read,
    }


def _progression_warning(found: progression.Progression) -> list[str]:
    text = found.warning()
    return [] if text is None else [text]


def _flat(stack: np.ndarray) -> np.ndarray:
    """``(groups, frames, markers, 3)`` as ``(groups * frames, markers, 3)``."""
    return stack.reshape(-1, *stack.shape[2:])


def _recording_difference(
    ref: np.ndarray,
    cand: np.ndarray,
    labels: tuple[str, ...],
    rate: float,
    options: ComparisonOptionsV2,
) -> decomposition.Decomposition:
    """The ``difference`` option without cycles: the paired recordings before any alignment
    (its timing is the lag of each marker, in seconds)."""
    if not math.isfinite(rate) or rate <= 0:
        raise OptionsNotApplicable(
            "difference without cycles gives each marker's timing in seconds, but the "
            "recordings are at different rates and preprocess.resample is off."
        )
    max_lag = None
    if options.time.max_lag_s is not None:
        max_lag = max(1, round(options.time.max_lag_s * rate))
    return decomposition.decompose_recordings(ref, cand, labels, rate, max_lag)


def _indicator_fields(
    sums: MarkerSums,
    pairs: MarkerPairs,
    weights: np.ndarray | None,
    reference: Recording,
    candidate: Recording,
    rows: int,
) -> dict[str, Any]:
    """The result's indicator fields (and the coverage warnings) from the kernel's sums.

    ``rows``: the (frame or cycle point) rows compared, for the coverage.
    Raises ``NoOverlappingSamples`` when no sample counts.
    """
    samples = int(sums.counts.sum())
    if samples == 0:
        raise NoOverlappingSamples(
            no_overlap_message(reference.frames, candidate.frames, pairs.labels, rows)
        )
    found = measures.indicators_from_sums(sums, pairs.labels, weights)
    sections = indicator_sections(found)
    coverage = samples / (rows * pairs.count)
    absent = [marker.label for marker in found.per_marker if marker.samples == 0]
    pooled_r = sections["indicators"]["pearson"]
    return {
        **sections,
        "algorithm_version": ALGORITHM_VERSION,
        "frames_compared": rows,
        "markers_compared": pairs.count,
        "samples_compared": samples,
        "coverage": significant_one(coverage),
        "weighted": weights is not None,
        "anticorrelated": pooled_r is not None and pooled_r < 0.0,
        "unmatched": {
            "reference": list(pairs.unmatched_reference),
            "candidate": list(pairs.unmatched_candidate),
        },
        "set_aside": {
            "reference": set_aside_section(reference),
            "candidate": set_aside_section(candidate),
        },
        "coverage_warnings": coverage_warnings(coverage, absent),
    }


def _facts(recording: Recording) -> dict[str, Any]:
    rate = float(recording.rate_hz)
    return {
        "frames": recording.frames,
        "rate_hz": rate if math.isfinite(rate) else None,
        "markers": recording.markers,
    }


def _columns(positions: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """The paired marker columns, C-ordered (what the measures reshape without copying).

    Files of one marker set usually pair every column in order: then no copy at
    all. ``positions[:, columns]`` would give a strided array, slow to reduce.
    """
    if len(columns) == positions.shape[1] and np.array_equal(columns, np.arange(len(columns))):
        return positions
    return np.take(positions, columns, axis=1)


def _prepare(
    recording: Recording, options: ComparisonOptionsV2, role: str, to_rate: float | None
) -> _Prepared:
    window = options.window.reference if role == "reference" else options.window.candidate
    cut, kept = apply_window(recording, window, role)
    positions = cut.positions_mm
    rate = cut.rate_hz
    if (
        to_rate is not None
        and options.preprocess.resample
        and not math.isclose(rate, to_rate, rel_tol=1e-9)
    ):
        positions = signals.resample(positions, rate, to_rate)
        cut = dataclasses.replace(
            cut,
            positions_mm=positions,
            rate_hz=to_rate,
            events=rescale_events(cut.events, to_rate / rate),
        )
        rate = to_rate
    gap_fill = lowpass = None
    if options.preprocess.fill_gaps is not None:
        fill = options.preprocess.fill_gaps
        positions, gap_fill = signals.fill_gaps(positions, fill.max_frames, fill.method)
    if options.preprocess.lowpass is not None:
        low = options.preprocess.lowpass
        if low.cutoff_hz >= rate / 2:
            raise OptionsNotApplicable(
                f"preprocess.lowpass.cutoff_hz {low.cutoff_hz:g} Hz is not below the {role}'s "
                f"Nyquist frequency ({rate / 2:g} Hz at {rate:g} Hz)."
            )
        positions, lowpass = signals.lowpass(positions, rate, low.cutoff_hz, low.order)
    if positions is not cut.positions_mm:
        cut = dataclasses.replace(cut, positions_mm=positions)
    return _Prepared(cut, kept, gap_fill, lowpass)


def _candidate_marker(options: ComparisonOptionsV2, reference_marker: Any) -> str | None:
    marker = options.cycles.marker if reference_marker is None else str(reference_marker)
    return None if marker is None else options.markers.map.get(marker, marker)


def _detect(
    recording: Recording,
    options: ComparisonOptionsV2,
    marker: str | None,
    *,
    context: str | None = None,
) -> cycle_detection.CycleDetection:
    cycles = options.cycles
    if cycles.mode == "whole":
        return cycle_detection.whole_recording(recording)
    if marker is not None and find_marker(recording, marker) is None:
        raise OptionsNotApplicable(f"cycles.marker names {marker!r}, which a recording lacks.")
    if cycles.mode == "auto":
        try:
            return _detect_cycles(recording, cycles, marker, context)
        except cycle_detection.NoCycles as exc:
            return cycle_detection.whole_recording(recording, exc.message)
    return _detect_cycles(recording, cycles, marker, context)


def _detect_cycles(
    recording: Recording, cycles: CycleOptions, marker: str | None, context: str | None
) -> cycle_detection.CycleDetection:
    return cycle_detection.detect_cycles(
        recording,
        cycles.mode,  # type: ignore[arg-type]
        event_label=cycles.event_label,
        event_context=cycles.event_context if context is None else context,
        marker=marker,
        axis=cycles.axis,
        min_period_s=cycles.min_period_s,
        max_period_s=cycles.max_period_s,
    )


def _align_time(
    ref: np.ndarray, cand: np.ndarray, options: ComparisonOptionsV2, rate: float
) -> tuple[np.ndarray, np.ndarray, dict[str, Any], np.ndarray | None]:
    """Both aligned in time, the alignment's section, and the DTW path (None unless DTW)."""
    mode = options.time.mode
    if mode == "none":
        n = min(len(ref), len(cand))
        return ref[:n], cand[:n], {"mode": "none", "frames": n}, None
    if mode == "lag":
        max_lag = None
        if options.time.max_lag_s is not None:
            max_lag = max(1, round(options.time.max_lag_s * _finite(rate)))
        found = timing.find_lag(ref, cand, max_lag)
        ref_part, cand_part = timing.overlap(ref, cand, found.lag_frames)
        return ref_part, cand_part, {"mode": "lag", **found.to_dict(_finite(rate))}, None
    window = None
    if options.time.dtw_window_s is not None:
        window = max(1, round(options.time.dtw_window_s * _finite(rate)))
    # The path is searched on gap-filled copies: dtw fills a missing sample with
    # its channel's mean, which would make every gap a large cost. The indicators
    # are computed on the data as they are, along that path.
    warped = timing.dtw(_bridged(ref), _bridged(cand), window)
    ref_part, cand_part = timing.warp(ref, cand, warped.path)
    section = {"mode": "dtw", **warped.to_dict(_finite(rate))}
    return ref_part, cand_part, section, warped.path


def _bridged(positions: np.ndarray) -> np.ndarray:
    filled, _ = signals.fill_gaps(positions, max(1, len(positions)), "linear")
    return filled


def _finite(rate: float) -> float:
    if not math.isfinite(rate) or rate <= 0:
        raise OptionsNotApplicable(
            "The recordings are at different rates and preprocess.resample is off: "
            "seconds in time options have no single meaning."
        )
    return rate


@dataclass(frozen=True, slots=True)
class _Pairing:
    kind: str  # "mean" | "index"
    reference_cycles: tuple[int, ...]  # for each pair, the reference cycle (-1: the mean cycle)
    candidate_cycles: tuple[int, ...]


def _cycle_pairs(
    ref: np.ndarray,
    cand: np.ndarray,
    detections: tuple[cycle_detection.CycleDetection, cycle_detection.CycleDetection],
    options: ComparisonOptionsV2,
) -> tuple[np.ndarray, np.ndarray, _Pairing, tuple[np.ndarray, np.ndarray]]:
    """The paired stacks the indicators compare, their pairing, and each recording's own
    time-normalised cycles ``(cycles, points, markers, 3)`` (NaN where a marker is missing)."""
    points = options.cycles.points
    ref_cycles = cycle_detection.normalise_cycles(ref, detections[0].cycles, points)
    cand_cycles = cycle_detection.normalise_cycles(cand, detections[1].cycles, points)
    own = (ref_cycles, cand_cycles)
    if options.cycles.pairing == "index":
        g = min(len(ref_cycles), len(cand_cycles))
        pairing = _Pairing("index", tuple(range(g)), tuple(range(g)))
        return ref_cycles[:g], cand_cycles[:g], pairing, own
    # Every candidate cycle against the reference's mean cycle: which of a
    # rower's strokes is "the same" as which of the reference's is arbitrary.
    mean = _nanmean(ref_cycles)
    g = len(cand_cycles)
    pairing = _Pairing("mean", (-1,) * g, tuple(range(g)))
    return np.repeat(mean[None], g, axis=0), cand_cycles, pairing, own


def _own_cycles_aligned(
    own: tuple[np.ndarray, np.ndarray],
    ref_stack: np.ndarray,
    cand_stack: np.ndarray,
    pairing: _Pairing,
    options: ComparisonOptionsV2,
) -> tuple[np.ndarray, np.ndarray]:
    """Each recording's own cycles as the space alignment left them (what SPM and the
    decomposition see).

    Paired by index, the stacks are the recordings' own first cycles, aligned. Paired
    with the reference's mean, the candidate's stack is its own cycles, aligned (a
    rigid fit moves the candidate only); the reference's own cycles get the same
    per-cycle translation, which needs no partner.
    """
    if pairing.kind == "index":
        return ref_stack, cand_stack
    ref_cycles = own[0]
    space = options.space
    if space.mode == "translation":
        remove = (
            spatial.remove_mean if space.translation == "mean" else spatial.remove_centroid_path
        )
        ref_cycles = np.stack([remove(cycle)[0] for cycle in ref_cycles])
    return ref_cycles, cand_stack


def _nanmean(stack: np.ndarray) -> np.ndarray:
    present = np.isfinite(stack)
    total = np.where(present, stack, 0.0).sum(axis=0)
    count = present.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean: np.ndarray = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return mean


def _align_space(
    ref: np.ndarray,
    cand: np.ndarray,
    options: ComparisonOptionsV2,
    weights: np.ndarray | None,
    *,
    per_cycle: bool,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    space = options.space
    if space.mode == "none":
        return ref, cand, {"mode": "none"}
    groups = range(len(ref)) if per_cycle else [0]
    ref_out, cand_out = ref.copy(), cand.copy()
    found: list[dict[str, Any]] = []
    for g in groups:
        if space.mode == "translation" and space.translation == "mean":
            ref_out[g], ref_offset = spatial.remove_mean(ref[g])
            cand_out[g], cand_offset = spatial.remove_mean(cand[g])
            found.append(
                {
                    "reference_offset_mm": _list(ref_offset),
                    "candidate_offset_mm": _list(cand_offset),
                }
            )
        elif space.mode == "translation":
            ref_out[g], _ = spatial.remove_centroid_path(ref[g])
            cand_out[g], _ = spatial.remove_centroid_path(cand[g])
        else:
            try:
                transform = spatial.kabsch(ref[g], cand[g], weights)
            except ValueError as exc:
                raise OptionsNotApplicable(f"space.mode 'rigid': {exc}") from None
            cand_out[g] = transform.apply(cand[g])
            found.append(transform.to_dict())
    section: dict[str, Any] = {"mode": space.mode}
    if space.mode == "translation":
        section["method"] = space.translation
    if found:
        if per_cycle:
            section["per_cycle"] = found
        else:
            section.update(found[0])
    return ref_out, cand_out, section


def _list(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values).ravel()]


def _preprocessing(
    reference: Recording,
    candidate: Recording,
    ref: _Prepared,
    cand: _Prepared,
    options: ComparisonOptionsV2,
) -> dict[str, Any]:
    resampled = None
    if cand.recording.rate_hz != candidate.rate_hz:
        resampled = {"from_hz": candidate.rate_hz, "to_hz": cand.recording.rate_hz}
    return {
        "resampled": resampled,
        "gap_fill": None
        if options.preprocess.fill_gaps is None
        else {
            "reference": ref.gap_fill.to_dict() if ref.gap_fill else None,
            "candidate": cand.gap_fill.to_dict() if cand.gap_fill else None,
        },
        "lowpass": None
        if options.preprocess.lowpass is None
        else {
            "reference": ref.lowpass.to_dict() if ref.lowpass else None,
            "candidate": cand.lowpass.to_dict() if cand.lowpass else None,
        },
    }


def _cycles_section(
    sums: MarkerSums,
    detections: tuple[cycle_detection.CycleDetection, cycle_detection.CycleDetection],
    pairing: _Pairing,
    weights: np.ndarray | None,
    ref: _Prepared,
    cand: _Prepared,
    options: ComparisonOptionsV2,
) -> dict[str, Any]:
    """Each cycle pair's pooled indicators (from the same kernel call's per-cycle sums)."""
    pooled = measures.per_cycle_pooled(sums, weights)
    numbers = significant(
        np.array([[c.pearson, c.mse, c.rmse, c.mae] for c in pooled], dtype=float).reshape(-1, 4)
    )
    per_cycle: list[dict[str, Any]] = []
    for g, (r_index, c_index) in enumerate(
        zip(pairing.reference_cycles, pairing.candidate_cycles, strict=True)
    ):
        r, mse, rmse, mae = numbers[4 * g : 4 * g + 4]
        per_cycle.append(
            {
                "index": g,
                "reference_cycle": None if r_index < 0 else r_index,
                "candidate_cycle": c_index,
                "pearson": r,
                "mse": mse,
                "rmse": rmse,
                "mae": mae,
                "samples": pooled[g].samples,
                "undefined": {key: r.value for key, r in pooled[g].undefined.items()},
            }
        )
    summary: dict[str, Any] = {}
    for key in ("pearson", "mse", "rmse", "mae"):
        values = np.array([e[key] for e in per_cycle if e[key] is not None], dtype=float)
        summary[key] = {
            "mean": significant_one(float(values.mean())) if len(values) else None,
            "sd": significant_one(float(values.std(ddof=1))) if len(values) > 1 else None,
            "cycles": len(values),
        }
    ranked = [e for e in per_cycle if e["pearson"] is not None]
    ranked.sort(key=lambda e: (-e["pearson"], e["rmse"] if e["rmse"] is not None else math.inf))
    return {
        "pairing": pairing.kind,
        "points": options.cycles.points,
        "reference": detections[0].to_dict(ref.recording.rate_hz),
        "candidate": detections[1].to_dict(cand.recording.rate_hz),
        "per_cycle": per_cycle,
        "summary": summary,
        "most_similar": ranked[0]["index"] if ranked else None,
        "least_similar": ranked[-1]["index"] if ranked else None,
    }


def _warnings(ref: _Prepared, cand: _Prepared, options: ComparisonOptionsV2) -> list[str]:
    """The rate and frame warnings of the recordings as compared (after preprocessing)."""
    warnings = []
    ref_rate, cand_rate = ref.recording.rate_hz, cand.recording.rate_hz
    if not math.isclose(ref_rate, cand_rate, rel_tol=1e-6):
        warnings.append(
            f"The point rates differ (reference {ref_rate:g} Hz, candidate {cand_rate:g} Hz) and "
            "preprocess.resample is off: frames are compared index by index, not at equal times."
        )
    if options.time.mode == "none" and options.cycles.mode == "none" and options.rowing is None:
        n_ref, n_cand = ref.recording.frames, cand.recording.frames
        if n_ref != n_cand:
            longer = "reference" if n_ref > n_cand else "candidate"
            warnings.append(
                f"After preprocessing the reference has {n_ref} frames and the candidate "
                f"{n_cand}: the last {abs(n_ref - n_cand)} frames of the {longer} "
                "were not compared."
            )
    return warnings
