"""The options of a comparison, versioned so that stored options stay readable.

Schema 2 (the current one) drives the whole analysis: preprocessing, the
markers and time windows compared, alignment in time (lag or DTW) or by
cycles or rowing strokes, alignment in space. Its defaults are the paper's
frame-by-frame comparison of the markers, model points (segment frames, centre
of mass) set aside, so ``{}`` gives the paper's numbers on files without them.
Schema 1 (``{"schema_version": 1, "method": "frame_by_frame"}``) is still
accepted; it means exactly the paper (no resampling, every point kept).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Annotated, Any, Final, Literal

import orjson
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from services.errors import FieldError, InvalidOptions
from services.text import NUL_FREE_PATTERN, StoredStr, storable

# Labels are stored with the comparison (JSONB), so no NUL (services.text).
_Label = Annotated[StoredStr, Field(min_length=1, max_length=255)]
# A label as a mapping's key: the same rule, stated for JSON Schema as the
# object's propertyNames (pydantic would otherwise write patternProperties,
# which leave other keys unconstrained).
_LabelKey = Annotated[str, AfterValidator(storable), Field(min_length=1, max_length=255)]
_LABEL_KEYS: dict[str, Any] = {
    "propertyNames": {"minLength": 1, "maxLength": 255, "pattern": NUL_FREE_PATTERN}
}
# Bounds on numbers, so that no option overflows when multiplied by a rate
# (start_s = 1e308 once reached the worker): finite, and no more than a
# recording could mean. A million seconds is 11.6 days of capture.
MAX_SECONDS = 1e6
MAX_HZ = 1e6
MAX_WEIGHT = 1e6
_Weight = Annotated[float, Strict(), Field(ge=0, le=MAX_WEIGHT, allow_inf_nan=False)]
_Seconds = Annotated[float, Strict(), Field(gt=0, le=MAX_SECONDS, allow_inf_nan=False)]


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ComparisonOptionsV1(_Options):
    schema_version: Literal[1] = 1
    method: Literal["frame_by_frame"] = "frame_by_frame"


class GapFillOptions(_Options):
    max_frames: int = Field(default=10, ge=1, le=10_000)
    method: Literal["linear", "cubic"] = "linear"


class LowpassOptions(_Options):
    cutoff_hz: Annotated[float, Strict()] = Field(gt=0, le=MAX_HZ, allow_inf_nan=False)
    order: int = Field(default=4, ge=1, le=8)


class PreprocessOptions(_Options):
    # A no-op when the rates are equal; index-by-index frames at different
    # rates are not the same instants, so resampling is the default.
    resample: Annotated[bool, Strict()] = True
    fill_gaps: GapFillOptions | None = None
    lowpass: LowpassOptions | None = None


class SpaceOptions(_Options):
    mode: Literal["none", "translation", "rigid"] = "none"
    # translation only: remove the mean position, or the per-frame centroid of
    # the markers (which also removes walking progression).
    translation: Literal["mean", "centroid_path"] = "mean"


class TimeOptions(_Options):
    mode: Literal["none", "lag", "dtw"] = "none"
    max_lag_s: _Seconds | None = None
    dtw_window_s: _Seconds | None = None


class CycleOptions(_Options):
    # auto: events, else a marker; if neither finds a cycle, each recording is one
    # (whole, time-normalised) with a warning. whole: always so.
    mode: Literal["none", "auto", "events", "marker", "whole"] = "none"
    event_label: _Label = "Foot Strike"
    event_context: _Label | None = None
    marker: _Label | None = None  # the reference's label; mapped for the candidate
    # A lab axis, or its opposite: cycles start at the minima along it.
    axis: Literal["auto", "x", "y", "z", "-x", "-y", "-z"] = "auto"
    min_period_s: _Seconds | None = None
    max_period_s: _Seconds | None = None
    points: int = Field(default=101, ge=11, le=1001)
    pairing: Literal["mean", "index"] = "mean"

    @model_validator(mode="after")
    def _periods_ordered(self) -> CycleOptions:
        low, high = self.min_period_s, self.max_period_s
        if low is not None and high is not None and low >= high:
            raise ValueError("min_period_s must be below max_period_s")
        return self


class MarkerOptions(_Options):
    # reference label -> candidate label, for files whose marker sets are named differently
    map: dict[_LabelKey, _Label] = Field(
        default_factory=dict, max_length=1000, json_schema_extra=_LABEL_KEYS
    )
    subset: list[_Label] | None = Field(default=None, min_length=1, max_length=1000)
    weights: dict[
        _LabelKey, Annotated[float, Strict(), Field(ge=0, le=MAX_WEIGHT, allow_inf_nan=False)]
    ] = Field(default_factory=dict, max_length=1000, json_schema_extra=_LABEL_KEYS)
    # Pair markers whose labels differ (name, synonym, then trajectory); map entries win.
    auto_map: Annotated[bool, Strict()] = False
    # Segment frames and centre-of-mass points are model output, not markers
    # (services.analysis.model_points): set aside unless asked to keep them.
    model_points: Literal["set_aside", "keep"] = "set_aside"

    @field_validator("map")
    @classmethod
    def _map_one_to_one(cls, mapping: dict[str, str]) -> dict[str, str]:
        targets = list(mapping.values())
        if len(set(targets)) != len(targets):
            raise ValueError("two reference labels are mapped to the same candidate label")
        return mapping


class RowingOptions(_Options):
    # The reference's handle label (mapped for the candidate); None: the one label
    # saying "handle" in each recording.
    handle: _Label | None = None


class SpmOptions(_Options):
    """Statistical Parametric Mapping of each marker's cycles (``services.analysis.spm``)."""

    # Above 0.5 a two-tailed test's half-alpha threshold would fall below the median.
    alpha: Annotated[float, Strict()] = Field(default=0.05, gt=0, le=0.5, allow_inf_nan=False)
    test: Literal["hotellings2", "ttest2"] = "hotellings2"


class WindowOptions(_Options):
    start_s: Annotated[float, Strict()] | None = Field(
        default=None, ge=0, le=MAX_SECONDS, allow_inf_nan=False
    )
    end_s: _Seconds | None = None

    @model_validator(mode="after")
    def _ordered(self) -> WindowOptions:
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError("end_s must be after start_s")
        return self


class WindowsOptions(_Options):
    reference: WindowOptions = WindowOptions()
    candidate: WindowOptions = WindowOptions()


# The cycle modes that find cycles: "whole" is one per recording, "none" none.
_CYCLE_FINDING: Final = ("auto", "events", "marker")
# _one_time_alignment and _spm_needs_cycles below, for JSON Schema: not a cycle
# mode together with a lag or DTW alignment; spm only with cycles or rowing.
_CROSS_FIELD_RULES: dict[str, Any] = {
    "allOf": [
        {
            "not": {
                "required": ["cycles", "time"],
                "properties": {
                    "cycles": {
                        "required": ["mode"],
                        "properties": {"mode": {"enum": ["auto", "events", "marker", "whole"]}},
                    },
                    "time": {
                        "required": ["mode"],
                        "properties": {"mode": {"enum": ["lag", "dtw"]}},
                    },
                },
            }
        },
        {
            "if": {"required": ["spm"], "properties": {"spm": {"not": {"type": "null"}}}},
            "then": {
                "anyOf": [
                    {
                        "required": ["cycles"],
                        "properties": {
                            "cycles": {
                                "required": ["mode"],
                                "properties": {"mode": {"enum": list(_CYCLE_FINDING)}},
                            }
                        },
                    },
                    {"required": ["rowing"], "properties": {"rowing": {"not": {"type": "null"}}}},
                ]
            },
        },
    ]
}


class ComparisonOptionsV2(_Options):
    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra=_CROSS_FIELD_RULES)

    schema_version: Literal[2] = 2
    preprocess: PreprocessOptions = PreprocessOptions()
    markers: MarkerOptions = MarkerOptions()
    window: WindowsOptions = WindowsOptions()
    time: TimeOptions = TimeOptions()
    cycles: CycleOptions = CycleOptions()
    space: SpaceOptions = SpaceOptions()
    # Declared after time and cycles: its validator reads them.
    rowing: RowingOptions | None = None
    # Declared after cycles and rowing: its validator reads them.
    spm: SpmOptions | None = None
    # Each marker's offset, gain, timing and shape (services.analysis.decomposition):
    # always with cycles; without, on request (it adds a lag search per marker).
    difference: Annotated[bool, Strict()] = False

    @field_validator("cycles")
    @classmethod
    def _one_time_alignment(cls, cycles: CycleOptions, info: ValidationInfo) -> CycleOptions:
        time = info.data.get("time")
        if cycles.mode != "none" and time is not None and time.mode != "none":
            # Cycles are time-normalised already; a lag or DTW on top has no meaning.
            raise ValueError(
                f"cycles.mode {cycles.mode!r} needs time.mode 'none', not {time.mode!r}"
            )
        return cycles

    @field_validator("rowing")
    @classmethod
    def _rowing_gives_the_cycles(
        cls, rowing: RowingOptions | None, info: ValidationInfo
    ) -> RowingOptions | None:
        if rowing is None:
            return rowing
        cycles, time = info.data.get("cycles"), info.data.get("time")
        # The strokes are the cycles (catch to catch, whatever the lab axes);
        # cycles.points and cycles.pairing still say how they are compared.
        if cycles is not None and cycles.mode != "none":
            raise ValueError(
                f"rowing finds the cycles (its strokes): cycles.mode must be 'none', "
                f"not {cycles.mode!r}"
            )
        if time is not None and time.mode != "none":
            raise ValueError(
                f"rowing compares stroke by stroke: time.mode must be 'none', not {time.mode!r}"
            )
        return rowing

    @field_validator("spm")
    @classmethod
    def _spm_needs_cycles(cls, spm: SpmOptions | None, info: ValidationInfo) -> SpmOptions | None:
        if spm is None or "cycles" not in info.data or "rowing" not in info.data:
            return spm  # an invalid cycles or rowing is named already
        cycles, rowing = info.data["cycles"], info.data["rowing"]
        # SPM tests one group of cycles against another: "whole" gives one per recording.
        if rowing is None and cycles.mode not in _CYCLE_FINDING:
            raise ValueError(
                f"spm compares cycles: it needs cycles.mode 'auto', 'events' or 'marker' "
                f"(or rowing), not cycles.mode {cycles.mode!r}"
            )
        return spm


ComparisonOptions = ComparisonOptionsV2
CURRENT_SCHEMA_VERSION = 2


def parse_options(raw: dict[str, Any] | None) -> ComparisonOptionsV2:
    """Options of either schema as schema 2; raises ``InvalidOptions`` naming the bad fields.

    Equal options give the same object, parsed once (a worker parses every
    run's stored options, nearly always the same few): the model is frozen and
    nothing mutates its dicts and lists, so it is shared; do not mutate them.
    Invalid options are parsed (and raise) every time.
    """
    raw = {} if raw is None else raw
    try:
        key = orjson.dumps(raw, option=orjson.OPT_SORT_KEYS)
    except TypeError:  # not JSON (a non-str key, a foreign type): parsed, not kept
        return _parse_options(raw)
    with _PARSED_LOCK:
        found = _PARSED.get(key)
        if found is not None:
            _PARSED.move_to_end(key)
    # Equal as well as written alike: NaN and infinity are written null, as None
    # is, and a tuple as a list is.
    if found is not None and found[0] == raw:
        return found[1]
    parsed = _parse_options(raw)
    # Kept only if the key reads back as these very options (never with a NaN or
    # a tuple in them): a later hit is then options equal to these.
    kept = orjson.loads(key)
    if kept == raw:
        with _PARSED_LOCK:
            _PARSED[key] = (kept, parsed)
            _PARSED.move_to_end(key)
            while len(_PARSED) > _PARSED_MAX:
                _PARSED.popitem(last=False)
    return parsed


# parse_options' memory: canonical JSON of the raw options (keys sorted; True,
# 1 and 1.0 written apart) -> (a copy of them, as JSON reads them back, and
# their model), least recently used first. Bounded: options with a thousand
# labels mapped are tens of KB.
_PARSED: Final[OrderedDict[bytes, tuple[dict[str, Any], ComparisonOptionsV2]]] = OrderedDict()
_PARSED_MAX: Final = 64
_PARSED_LOCK: Final = threading.Lock()  # the API parses in a thread pool


def _parse_options(raw: dict[str, Any]) -> ComparisonOptionsV2:
    try:
        if _is_v1(raw):
            ComparisonOptionsV1.model_validate(raw)
            # Schema 1 was the paper exactly: frames index by index, whatever the
            # rates, and every point of POINT that is a position, model output included.
            return ComparisonOptionsV2(
                preprocess=PreprocessOptions(resample=False),
                markers=MarkerOptions(model_points="keep"),
            )
        return ComparisonOptionsV2.model_validate(raw)
    except ValidationError as exc:
        raise InvalidOptions([_field_error(e) for e in exc.errors()]) from None


def validate_options(raw: dict[str, Any] | None) -> dict[str, Any]:
    """The options as given, with every default filled in (what a comparison stores).

    Schema 1 options are stored as schema 1, so that they read back as sent.
    """
    raw = {} if raw is None else raw
    if _is_v1(raw):
        try:
            return ComparisonOptionsV1.model_validate(raw).model_dump()
        except ValidationError as exc:
            raise InvalidOptions([_field_error(e) for e in exc.errors()]) from None
    return parse_options(raw).model_dump()


def _is_v1(raw: dict[str, Any]) -> bool:
    # Schema 1 defaulted its version: {"method": ...} alone is schema 1.
    version = raw.get("schema_version")
    return version == 1 or (version is None and "method" in raw)


def _field_error(error: Any) -> FieldError:
    return FieldError(field=".".join(str(part) for part in error["loc"]), message=str(error["msg"]))
