"""What a comparison returns: the one definition of the result (schema 2).

The pipeline (``services.analysis.pipeline.analyse``) builds a ``ComparisonResult``;
the worker stores ``to_json()`` in ``comparison_results.result``; the API serves
that JSON as stored; the report, the CLI, the client and the webhooks read its
fields; OpenAPI describes it from ``ComparisonResult.model_json_schema()``.

Compact by design: the result carries the numbers (pooled, per axis, per
marker, per cycle) and nothing per frame. Curves (each recording's mean cycle
per marker, the DTW path, the SPM statistic) are a float32 blob beside it
(``services.results.curves``), served by ``GET /v1/comparisons/{id}/curves``.
Within a marker, ``per_axis`` holds each indicator as ``[x, y, z]``; numbers
are kept to 12 significant digits (``services.results.rounding``). Why a value is null is a
short ``Reason`` code, keyed by the value's path (``"cmc"``,
``"per_axis.y.cmc"``; top level: ``"pooled.cmc"``...), with the prose in
the README.

Schema 1 (algorithm ``c3dsim-2`` and ``paper-1``, stored before) stays as it
was stored and is served so; ``services.results.legacy`` reads it into this
model for the report and the CLI.
"""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any, Final, Generic, Literal, NamedTuple, TypeVar

from pydantic import BaseModel, ConfigDict, Field

from services.options import ComparisonOptionsV2

SCHEMA_VERSION: Final = 2
AXES: Final = ("x", "y", "z")


class Reason(StrEnum):
    """Why an indicator is null (the README's table gives each one's prose)."""

    NO_SAMPLES = "no_samples"  # no sample counts (marker never present in both; weight 0)
    ONE_SAMPLE = "one_sample"  # 1 sample: a correlation needs 2
    REFERENCE_STILL = "reference_still"  # the reference does not move (zero variance)
    CANDIDATE_STILL = "candidate_still"  # the candidate does not move
    BOTH_STILL = "both_still"  # neither moves
    NO_RANGE = "no_range"  # the reference's range of motion is 0 (RMSE %ROM)
    NO_CYCLE_VARIANCE = "no_cycle_variance"  # CMC: neither varies within a cycle
    COMPLEX = "complex"  # CMC: between-recording variance exceeds the total
    NONE_DEFINED = "none_defined"  # a mean over channels none of which is defined
    OVERFLOW = "overflow"  # the sums overflow float64

    @property
    def text(self) -> str:
        """The sentence for people (the README's table holds the same)."""
        return REASON_TEXT[self]


REASON_TEXT: Final[dict[Reason, str]] = {
    Reason.NO_SAMPLES: "no sample counts: the marker is never present in both recordings "
    "(or every marker with weight > 0 is absent)",
    Reason.ONE_SAMPLE: "only 1 sample counts: a correlation needs at least 2",
    Reason.REFERENCE_STILL: "the reference does not move there (zero variance)",
    Reason.CANDIDATE_STILL: "the candidate does not move there (zero variance)",
    Reason.BOTH_STILL: "neither recording moves there (zero variance)",
    Reason.NO_RANGE: "the reference's range of motion is 0: no percentage of it",
    Reason.NO_CYCLE_VARIANCE: "neither recording varies within a cycle (zero total variance)",
    Reason.COMPLEX: "the CMC is complex: the variance between the recordings exceeds the "
    "total variance (opposite or uncorrelated curves)",
    Reason.NONE_DEFINED: "undefined wherever it would be averaged from (see per_axis)",
    Reason.OVERFLOW: "too large for float64 (the coordinates overflow the sums)",
}


Num = float | None
T = TypeVar("T")
Undefined = dict[str, Reason]


class _Model(BaseModel):
    # Extra fields are ignored, not refused: a reader of an older version
    # keeps reading a newer result.
    model_config = ConfigDict(frozen=True, extra="ignore")


class LinearFit(_Model):
    """Candidate against reference, y = a1 x + a0: amplitude ratio, offset (mm), R² of shape."""

    a1: Num = None
    a0: Num = Field(default=None, description="mm")
    r2: Num = None


class Indicators(_Model):
    """Every indicator of one level (pooled, one axis, one marker)."""

    pearson: Num = None
    mse: Num = Field(default=None, description="mm²")
    rmse: Num = Field(default=None, description="mm")
    mae: Num = Field(default=None, description="mm")
    rmse_pct_rom: Num = Field(default=None, description="% of the reference's range of motion")
    cmc: Num = None
    linear_fit: LinearFit = LinearFit()


class PooledIndicators(Indicators):
    cmc_undefined_channels: int = Field(
        default=0, description="channels of markers with weight > 0 whose CMC is null"
    )


XYZ = Annotated[list[Num], Field(min_length=3, max_length=3, description="[x, y, z]")]


class AxisLinearFit(_Model):
    a1: XYZ
    a0: XYZ
    r2: XYZ


class AxisSeries(_Model):
    """One marker's indicators per axis, each ``[x, y, z]`` (its RMSE is sqrt(mse))."""

    pearson: XYZ
    mse: XYZ
    mae: XYZ
    rmse_pct_rom: XYZ
    cmc: XYZ
    linear_fit: AxisLinearFit


class MarkerResult(_Model):
    """One paired marker: its indicators over its 3 axes, and per axis."""

    label: str
    frames: int = Field(description="samples (frames, or cycle points) counted for this marker")
    pearson: Num = None
    mse: Num = Field(default=None, description="mm²")
    rmse: Num = Field(default=None, description="mm")
    mae: Num = Field(default=None, description="mm")
    rmse_pct_rom: Num = None
    cmc: Num = None
    linear_fit: LinearFit = LinearFit()
    per_axis: AxisSeries
    undefined: Undefined = Field(default_factory=dict)


class PerAxis(_Model):
    """Every marker pooled, one axis at a time."""

    x: Indicators
    y: Indicators
    z: Indicators

    def axis(self, name: str) -> Indicators:
        return {"x": self.x, "y": self.y, "z": self.z}[name]


class Mirror(_Model):
    """The pooled r with the candidate's x, y or z negated, against the plain pooled r."""

    pearson: Num = None
    reflected: dict[Literal["x", "y", "z"], Num]
    best_axis: Literal["x", "y", "z"] | None = None
    suspected: bool = False


class Sides(_Model, Generic[T]):
    reference: T
    candidate: T


class RecordingFacts(_Model):
    frames: int | None = None
    rate_hz: float | None = None
    markers: int | None = None


class WindowFrames(_Model):
    start_frame: int
    end_frame: int
    start_s: float
    end_s: float


class Resampled(_Model):
    from_hz: float
    to_hz: float


class GapFillReport(_Model):
    max_frames: int
    method: str
    samples_filled: int
    gaps_filled: int
    gaps_left: int
    per_marker_filled: list[int] = Field(default_factory=list)


class LowpassReport(_Model):
    cutoff_hz: float
    order: int
    runs_filtered: int
    runs_left: int
    samples_left: int
    design_cutoff_hz: float


class Preprocessing(_Model):
    resampled: Resampled | None = None
    gap_fill: Sides[GapFillReport | None] | None = None
    lowpass: Sides[LowpassReport | None] | None = None


class NoTimeAlignment(_Model):
    mode: Literal["none"] = "none"
    frames: int | None = Field(default=None, description="frames compared index by index")


class LagAlignment(_Model):
    mode: Literal["lag"] = "lag"
    lag_frames: int
    lag_s: float
    pearson: Num = None
    max_lag_frames: int
    overlap_frames: int


class DtwPath(_Model):
    """The warping path in brief; its points are in the curves (``dtw_path``)."""

    length: int
    start: list[int]
    end: list[int]
    max_deviation_frames: float
    mean_deviation_frames: float
    max_deviation_s: float
    mean_deviation_s: float


class DtwAlignment(_Model):
    mode: Literal["dtw"] = "dtw"
    distance_mm: Num = None
    normalised_distance_mm: Num = None
    window_frames: int | None = None
    window_s: float | None = None
    downsample: int = 1
    path: DtwPath


class CycleTimeAlignment(_Model):
    mode: Literal["cycles"] = "cycles"


TimeAlignment = Annotated[
    NoTimeAlignment | LagAlignment | DtwAlignment | CycleTimeAlignment,
    Field(discriminator="mode"),
]


class Offsets(_Model):
    reference_offset_mm: list[Num]
    candidate_offset_mm: list[Num]


class RigidFit(_Model):
    rotation: list[list[float]]
    translation_mm: list[float]
    rotation_deg: float
    rms_residual_mm: float
    samples: int


class NoSpaceAlignment(_Model):
    mode: Literal["none"] = "none"


class TranslationAlignment(_Model):
    """``method`` mean: each recording's mean position removed (the offsets, or per cycle)."""

    mode: Literal["translation"] = "translation"
    method: Literal["mean", "centroid_path"]
    reference_offset_mm: list[Num] | None = None
    candidate_offset_mm: list[Num] | None = None
    per_cycle: list[Offsets] | None = None


class RigidAlignment(_Model):
    """The rigid fit of the candidate onto the reference (``per_cycle`` with cycles)."""

    mode: Literal["rigid"] = "rigid"
    rotation: list[list[float]] | None = None
    translation_mm: list[float] | None = None
    rotation_deg: float | None = None
    rms_residual_mm: float | None = None
    samples: int | None = None
    per_cycle: list[RigidFit] | None = None


SpaceAlignment = Annotated[
    NoSpaceAlignment | TranslationAlignment | RigidAlignment, Field(discriminator="mode")
]


class Alignment(_Model):
    time: TimeAlignment = NoTimeAlignment()
    space: SpaceAlignment = NoSpaceAlignment()


class Cycle(_Model):
    start: int
    end: int
    start_s: float
    duration_s: float


# CycleDetail's fields are one method's each: a null one is left out of the JSON, so
# the stored result carries the fields of the method that ran, not every method's nulls.
def _unset(value: object) -> bool:
    return value is None


def _optional(description: str | None = None) -> Any:
    return Field(default=None, exclude_if=_unset, description=description)


class CycleDetail(_Model):
    """How the cycles were found: the fields of the method that found them (others null)."""

    # events
    label: str | None = _optional("the event label used")
    context: str | None = _optional("the events' side (Left, Right, ...)")
    events: int | None = _optional()
    events_outside_recording: int | None = _optional()
    median_period_s: float | None = _optional()
    # marker (and the rowing strokes)
    marker: str | None = _optional("the marker whose path gave the cycles")
    marker_chosen: str | None = _optional("given, automatic or rowing")
    axis: list[float] | None = _optional("unit vector, lab axes")
    axis_mode: str | None = _optional()
    catch_side: str | None = _optional()
    period_frames: float | None = _optional("the period found, in frames (fractional)")
    period_s: float | None = _optional()
    periodicity: float | None = _optional()
    cutoff_hz: float | None = _optional()
    distance_frames: int | None = _optional()
    prominence_mm: float | None = _optional()
    boundaries: int | None = _optional()
    # whole: why no cycles were found
    why: str | None = _optional()


class CycleDetection(_Model):
    count: int
    source: str = Field(description="events, marker or whole")
    detail: CycleDetail = CycleDetail()
    cycles: list[Cycle]


class CycleIndicators(_Model):
    index: int
    reference_cycle: int | None = Field(description="null: the reference's mean cycle")
    candidate_cycle: int
    pearson: Num = None
    mse: Num = None
    rmse: Num = None
    mae: Num = None
    samples: int
    undefined: Undefined = Field(default_factory=dict)


class Spread(_Model):
    mean: Num = None
    sd: Num = None
    cycles: int


class CycleSummary(_Model):
    pearson: Spread
    mse: Spread
    rmse: Spread
    mae: Spread


class CyclesResult(_Model):
    pairing: Literal["mean", "index"]
    points: int
    reference: CycleDetection
    candidate: CycleDetection
    per_cycle: list[CycleIndicators]
    summary: CycleSummary
    most_similar: int | None = None
    least_similar: int | None = None


class MeanSD(_Model):
    """Mean and SD (``ddof=1``; 0 for one stroke) over the strokes."""

    mean: Num = None
    sd: Num = None


class StrokeSequence(_Model):
    """When each part's speed along the drive axis peaks, % of the drive (0 catch, 100 finish)."""

    legs_pct: Num = None
    trunk_pct: Num = None
    arms_pct: Num = None


class StrokeConsistency(_Model):
    """Stroke-to-stroke coefficients of variation (SD / mean)."""

    stroke_length_cv: Num = None
    drive_s_cv: Num = None


class RowingBodyMarkers(_Model):
    """The labels each part was measured from (empty: not found)."""

    seat: list[str]
    hip: list[str]
    shoulder: list[str]
    feet: list[str]


class RowingStrokes(_Model):
    """One recording's strokes as a coach reads them (``services.analysis.rowing``).

    Each stroke's own values are in the curves (``rowing_strokes``).
    """

    handle: str
    drive_axis: list[float] = Field(description="unit vector, lab frame, catch -> finish")
    catch_side: Literal["feet", "seat"] = Field(description="what told the catch from the finish")
    body_markers: RowingBodyMarkers
    strokes: int
    stroke_rate_spm: MeanSD
    drive_s: MeanSD
    recovery_s: MeanSD
    drive_recovery_ratio: MeanSD = Field(description="drive time over recovery time")
    stroke_length_mm: MeanSD
    handle_peak_speed_m_s: MeanSD
    sequence: StrokeSequence = Field(description="means over the strokes that measured each part")
    consistency: StrokeConsistency


class RowingDifference(_Model):
    """Candidate minus reference, for each mean (null where either is null)."""

    strokes: int
    stroke_rate_spm: Num = None
    drive_s: Num = None
    recovery_s: Num = None
    drive_recovery_ratio: Num = None
    stroke_length_mm: Num = None
    handle_peak_speed_m_s: Num = None
    sequence: StrokeSequence
    consistency: StrokeConsistency


class RowingResult(_Model):
    reference: RowingStrokes
    candidate: RowingStrokes
    difference: RowingDifference


PairedBy = Literal["map", "label", "name", "synonym", "trajectory"]


class MarkerPair(_Model):
    reference: str
    candidate: str
    by: PairedBy
    confidence: float = Field(description="1 for map, label, name and synonym pairs")
    distance_mm: Num = Field(default=None, description="trajectory pairs: RMS distance")


class MarkerPairing(_Model):
    """How ``markers.auto_map`` paired the markers (``services.analysis.marker_map``)."""

    pairs: list[MarkerPair]
    ambiguous: list[MarkerPair] = Field(
        default_factory=list, description="best trajectory guesses left out (each warned of)"
    )
    unpaired: Sides[list[str]]
    confidence_threshold: float
    warnings: list[str] = Field(default_factory=list)


# Where and how the two differ (issue 14): SPM over the cycles, each marker's
# difference decomposed, and whether the common translation dominates r. The
# dicts come from ``services.analysis.spm`` / ``decomposition`` / ``progression``'s
# ``to_dict``; an entry with figures and one with a ``reason`` are distinct
# models, so each is served with exactly its own keys (no nulls for the other's).

_FirstMatch = Field(union_mode="left_to_right")


class SpmCluster(_Model):
    """A stretch above the threshold: spm1d's interpolated endpoints, % of the cycle."""

    start_pct: float
    end_pct: float
    p: float = Field(description="cluster-level p value (random field theory)")


class SignedSpmCluster(SpmCluster):
    sign: Literal[-1, 1] = Field(description="+1: the candidate above the reference on this axis")


class SpmCycleCounts(_Model):
    reference: int = Field(description="reference cycles tested (marker present throughout)")
    candidate: int
    reference_left_out: int = Field(description="cycles with a missing sample of the marker")
    candidate_left_out: int


class SpmNotTested(_Model):
    """Why a marker (or one axis of it) has no test."""

    reason: Literal["too_few_cycles", "too_few_axes", "no_variation", "degenerate"]
    detail: str | None = None


class SpmAxis(_Model):
    threshold: float = Field(description="critical |t| at alpha, two-tailed (RFT)")
    max_statistic: float = Field(description="the largest |t| over the cycle")
    clusters: list[SignedSpmCluster]


class _MarkerSpmBase(_Model):
    label: str
    cycles: SpmCycleCounts
    axes: list[Literal["x", "y", "z"]] = Field(description="the axes tested (the moving ones)")


class MarkerHotelling(_MarkerSpmBase):
    """``hotellings2``: the 3D position as one variable."""

    threshold: float = Field(description="critical T² at alpha (random field theory)")
    max_statistic: float = Field(description="the largest T² over the cycle")
    clusters: list[SpmCluster]


class MarkerTtest(_MarkerSpmBase):
    """``ttest2``: each axis tested on its own (two-tailed)."""

    per_axis: dict[Literal["x", "y", "z"], Annotated[SpmNotTested | SpmAxis, _FirstMatch]]


class MarkerNotTested(SpmNotTested, _MarkerSpmBase):
    # Bases in this order: pydantic puts the last base's fields first (label first).
    pass


class SpmResult(_Model):
    """Statistical Parametric Mapping of each marker's cycles (``services.analysis.spm``).

    The statistic curves are in the curves (``spm_statistic``).
    """

    alpha: float
    test: Literal["hotellings2", "ttest2"]
    points: int = Field(description="points per cycle: 0 % at the first, 100 % at the last")
    corrected_across_markers: Literal[False] = Field(
        default=False, description="each marker (each axis with ttest2) is tested at alpha alone"
    )
    markers: list[Annotated[MarkerNotTested | MarkerTtest | MarkerHotelling, _FirstMatch]]


class DifferenceFigures(_Model):
    offset_mm: XYZ | None = Field(default=None, description="candidate minus reference, [x, y, z]")
    gain: XYZ | None = Field(
        default=None, description="candidate SD over reference SD, [x, y, z] (null: still axis)"
    )
    timing: Num = Field(default=None, description="positive: the candidate later (timing_unit)")
    shape_rmse_mm: Num = Field(default=None, description="left after timing, offset and gain")


class _Labelled(_Model):
    label: str


class MarkerDifferenceFigures(DifferenceFigures, _Labelled):
    # Bases in this order: pydantic puts the last base's fields first (label first).
    pass


class MarkerDifferenceMissing(MarkerDifferenceFigures):
    reason: str = Field(description="why some figures are null")


class DifferenceResult(_Model):
    """Each marker's difference decomposed (``services.analysis.decomposition``)."""

    timing_unit: Literal["pct_cycle", "s"]
    pooled: DifferenceFigures = Field(
        description="mean signed offset and timing, mean gain, RMS of the shape residuals"
    )
    per_marker: list[Annotated[MarkerDifferenceMissing | MarkerDifferenceFigures, _FirstMatch]]


class ProgressionResult(_Model):
    """The share of each recording's pooled variance in the all-marker centroid path."""

    reference_share: Num = None
    candidate_share: Num = None
    threshold: float = Field(description="dominates when either share reaches it")
    dominates: bool


class CurvesInfo(_Model):
    """What the curves blob holds (``GET /v1/comparisons/{id}/curves``)."""

    mean_cycle: bool = Field(default=False, description="each recording's mean cycle per marker")
    dtw_path: bool = Field(default=False, description="the DTW path's frame pairs")
    rowing_strokes: bool = Field(default=False, description="each rowing stroke's own values")
    spm_statistic: bool = Field(default=False, description="each marker's SPM statistic curve")


class Headline(NamedTuple):
    """A result's pooled figures: what the database copies beside it, to list and sort by."""

    pearson: Num
    mse: Num
    rmse: Num
    coverage: float
    frames_compared: int
    markers_compared: int


class ComparisonResult(_Model):
    """A comparison's result, schema 2: what the API serves and ``c3dsim compare --json`` prints."""

    schema_version: Literal[2] = SCHEMA_VERSION
    algorithm_version: str
    indicators: PooledIndicators
    frames_compared: int
    markers_compared: int
    samples_compared: int = Field(description="counted (frame, marker) samples")
    coverage: float
    weighted: bool = False
    per_axis: PerAxis
    per_marker: list[MarkerResult]
    undefined: Undefined = Field(default_factory=dict)
    mirror: Mirror
    anticorrelated: bool
    unmatched: Sides[list[str]]
    set_aside: Sides[dict[str, list[str]]] = Field(
        description="labels set aside, by reason (angle, force, unlabelled, model_point...)"
    )
    model_points_set_aside: Sides[int] | None = Field(
        default=None,
        description="points set aside as model output (segment frames, centre of mass); "
        "null: markers.model_points 'keep'",
    )
    markers: MarkerPairing | None = Field(default=None, description="null: no markers.auto_map")
    reference: RecordingFacts
    candidate: RecordingFacts
    warnings: list[str] = Field(default_factory=list)
    options: ComparisonOptionsV2
    preprocessing: Preprocessing | None = None
    window: Sides[WindowFrames] | None = None
    alignment: Alignment = Alignment()
    cycles: CyclesResult | None = None
    rowing: RowingResult | None = None
    spm: SpmResult | None = Field(default=None, description="null: no spm option")
    difference: DifferenceResult | None = Field(
        default=None, description="with cycles, or with the difference option; null otherwise"
    )
    progression: ProgressionResult | None = Field(
        default=None, description="null: computed before c3dsim-5"
    )
    curves: CurvesInfo | None = Field(
        default=None, description="null: this comparison stored no curves"
    )

    def headline(self) -> Headline:
        return Headline(
            pearson=self.indicators.pearson,
            mse=self.indicators.mse,
            rmse=self.indicators.rmse,
            coverage=self.coverage,
            frames_compared=self.frames_compared,
            markers_compared=self.markers_compared,
        )

    def to_json(self) -> bytes:
        """The compact JSON that is stored and served (no NaN: nulls carry the reasons)."""
        return self.model_dump_json().encode()

    def to_dict(self) -> dict[str, Any]:
        """The same JSON as Python objects (reasons as their code strings)."""
        return self.model_dump(mode="json")
