"""Rowing-ergometer strokes as a coach reads them, from the handle and body markers.

Definitions (also in the README):

* **Drive axis** ``u``: the first principal component of the handle's path
  (detrended), oriented from the catch to the finish.
* **Catch and finish**: the two extremes of the handle along its drive axis.
  On an ergometer the catch is the extreme nearest the flywheel, and the
  flywheel lies beyond the rower's feet, so the catch is the extreme nearest
  the feet: of the frames at the two ends of the handle's travel (5 % each),
  those where the handle is nearer the mean of the foot markers (ankle, heel,
  toe, metatarsal, foot-stretcher labels) are the catch side. Without foot markers,
  the body says it: at the finish the handle is drawn into the body, at the
  catch it is reached out in front, so the catch is the extreme where the
  handle is farthest from the seat (or hip) marker. With neither, the catch
  cannot be told from the finish and ``RowingNotApplicable`` says so.
* **Stroke**: catch to next catch. Catches are the minima of the handle's
  projection ``h(t) = p(t) . u``, found by ``cycles.cycles_from_marker`` (gap
  handling, period, prominence and all); the finish is the maximum of the
  smoothed projection between two catches.
* ``drive_s`` = finish - catch, ``recovery_s`` = next catch - finish,
  ``drive_recovery_ratio`` = drive_s / recovery_s, ``stroke_rate_spm`` = 60 /
  (next catch - catch), each per stroke, then mean and SD (``ddof=1``; 0 for
  one stroke) over strokes.
* ``stroke_length_mm`` = h(finish) - h(catch), the handle's travel along the
  drive axis; ``handle_peak_speed_m_s`` = the largest 3D speed of the handle
  during the drive.
* **Sequence**: the instant during the drive at which each part's speed along
  ``u`` peaks, in % of the drive (0 = catch, 100 = finish): legs from the seat
  marker (else the mean of the hip markers), trunk from shoulder minus hip (the
  mean of left and right of each; the seat stands in for missing hips), arms
  from handle minus shoulder. A part whose markers are missing is ``None``; a
  stroke where one of its markers has a gap longer than 0.25 s in the drive
  gives no value for that part.
* **Consistency**: coefficient of variation (SD / mean) of the per-stroke
  stroke length and drive time.

Positions are smoothed for timing and speed much as the cycle finder smooths
them: gaps bridged linearly, then a zero-lag 2nd-order Butterworth low-pass at
10 Hz, so 2 mm of marker noise does not become metres per second.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from services.analysis.cycles import (
    MAX_TRUSTED_GAP_S,
    Cycle,
    CycleDetection,
    NoCycles,
    cycles_from_marker,
)
from services.c3d.labels import match_keys, strip_prefix
from services.c3d.recording import Recording
from services.indicators.errors import NothingToCompare

CatchSide = Literal["feet", "seat"]

# Low-pass cut-off for timing and speeds. Higher than the cycle finder's 6 Hz:
# at racing rates the arm pull lasts 0.15-0.25 s, and a 6 Hz filter smears it
# enough to move its speed peak by 2 % of the drive (and the finish with it);
# 10 Hz keeps those pulses and still removes marker jitter.
ROWING_CUTOFF_HZ = 10.0
# The share of frames at each end of the handle's travel that stand for the
# catch and the finish when telling them apart.
END_SHARE = 0.05
# Below this handle travel there are no strokes to find (a real stroke is over 1 m).
MIN_TRAVEL_MM = 50.0

# Labels (case-folded, subject prefix removed) that name each role. A label
# matches when one of its separator-delimited words, or the label once
# separators are removed, starts with an entry (optionally after l/r/left/right).
_FEET = ("ank", "hee", "heel", "toe", "mt", "cal", "foot", "stretcher", "fm", "mal")
_SEAT = ("seat",)
_HIP = ("hip", "asi", "gtr", "troc")
_SHOULDER = ("sho", "acr")
_SIDE = re.compile(r"^(left|right|l|r)?(.*)$")
_SEPARATORS = re.compile(r"[\s_.\-]+")


class RowingNotApplicable(NothingToCompare):
    """The recording cannot be read as rowing strokes (no handle, no catch, no strokes)."""

    code = "rowing_not_applicable"


@dataclass(frozen=True, slots=True)
class MeanSD:
    mean: float
    sd: float

    def to_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "sd": self.sd}


@dataclass(frozen=True, slots=True)
class StrokeSequence:
    """When legs, trunk and arms peak during the drive, % of the drive (None: not measured)."""

    legs_pct: float | None
    trunk_pct: float | None
    arms_pct: float | None

    def to_dict(self) -> dict[str, float | None]:
        return {"legs_pct": self.legs_pct, "trunk_pct": self.trunk_pct, "arms_pct": self.arms_pct}


@dataclass(frozen=True, slots=True)
class Stroke:
    """One stroke: frames index the recording's arrays; catch..next_catch inclusive."""

    catch_frame: int
    finish_frame: int
    next_catch_frame: int
    rate_spm: float
    drive_s: float
    recovery_s: float
    drive_recovery_ratio: float
    length_mm: float
    handle_peak_speed_m_s: float
    sequence: StrokeSequence

    def to_dict(self) -> dict[str, Any]:
        return {
            "catch_frame": self.catch_frame,
            "finish_frame": self.finish_frame,
            "next_catch_frame": self.next_catch_frame,
            "rate_spm": self.rate_spm,
            "drive_s": self.drive_s,
            "recovery_s": self.recovery_s,
            "drive_recovery_ratio": self.drive_recovery_ratio,
            "length_mm": self.length_mm,
            "handle_peak_speed_m_s": self.handle_peak_speed_m_s,
            **self.sequence.to_dict(),
        }


@dataclass(frozen=True, slots=True)
class Consistency:
    """Stroke-to-stroke coefficients of variation (SD / mean, ``ddof=1``; 0 for one stroke)."""

    stroke_length_cv: float
    drive_s_cv: float

    def to_dict(self) -> dict[str, float]:
        return {"stroke_length_cv": self.stroke_length_cv, "drive_s_cv": self.drive_s_cv}


@dataclass(frozen=True, slots=True)
class BodyMarkers:
    """The labels each part of the sequence was measured from (empty: not found)."""

    seat: tuple[str, ...]
    hip: tuple[str, ...]
    shoulder: tuple[str, ...]
    feet: tuple[str, ...]

    def to_dict(self) -> dict[str, list[str]]:
        return {
            "seat": list(self.seat),
            "hip": list(self.hip),
            "shoulder": list(self.shoulder),
            "feet": list(self.feet),
        }


@dataclass(frozen=True, slots=True)
class RowingMetrics:
    """A recording's strokes and what a coach reads from them (see the module docstring)."""

    handle: str
    drive_axis: tuple[float, float, float]  # unit vector, lab frame, catch -> finish
    catch_side: CatchSide  # how the catch was told from the finish
    body: BodyMarkers
    strokes: int
    stroke_rate_spm: MeanSD
    drive_s: MeanSD
    recovery_s: MeanSD
    drive_recovery_ratio: MeanSD
    stroke_length_mm: MeanSD
    handle_peak_speed_m_s: MeanSD
    sequence: StrokeSequence  # means over the strokes that measured each part
    consistency: Consistency
    per_stroke: tuple[Stroke, ...]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the summary, and ``per_stroke`` (the bulky part) as a list."""
        return {
            "handle": self.handle,
            "drive_axis": list(self.drive_axis),
            "catch_side": self.catch_side,
            "body_markers": self.body.to_dict(),
            "strokes": self.strokes,
            "stroke_rate_spm": self.stroke_rate_spm.to_dict(),
            "drive_s": self.drive_s.to_dict(),
            "recovery_s": self.recovery_s.to_dict(),
            "drive_recovery_ratio": self.drive_recovery_ratio.to_dict(),
            "stroke_length_mm": self.stroke_length_mm.to_dict(),
            "handle_peak_speed_m_s": self.handle_peak_speed_m_s.to_dict(),
            "sequence": self.sequence.to_dict(),
            "consistency": self.consistency.to_dict(),
            "per_stroke": [s.to_dict() for s in self.per_stroke],
        }


def rowing_difference(reference: RowingMetrics, candidate: RowingMetrics) -> dict[str, Any]:
    """Candidate minus reference for each summary value (None where either is None)."""

    def minus(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None else b - a

    means = (
        "stroke_rate_spm",
        "drive_s",
        "recovery_s",
        "drive_recovery_ratio",
        "stroke_length_mm",
        "handle_peak_speed_m_s",
    )
    out: dict[str, Any] = {"strokes": candidate.strokes - reference.strokes}
    for name in means:
        out[name] = getattr(candidate, name).mean - getattr(reference, name).mean
    out["sequence"] = {
        part: minus(getattr(reference.sequence, part), getattr(candidate.sequence, part))
        for part in ("legs_pct", "trunk_pct", "arms_pct")
    }
    out["consistency"] = {
        name: getattr(candidate.consistency, name) - getattr(reference.consistency, name)
        for name in ("stroke_length_cv", "drive_s_cv")
    }
    return out


# --- markers ---------------------------------------------------------------------------


def _words(label: str) -> list[str]:
    """Case-folded words of a label without its subject prefix, plus the joined form."""
    bare = strip_prefix(label.strip())[1].casefold()
    words = [w for w in _SEPARATORS.split(bare) if w]
    return [*words, "".join(words)]


def _names(label: str, stems: Sequence[str]) -> bool:
    for word in _words(label):
        match = _SIDE.match(word)
        rest = match.group(2) if match else word
        if any(word.startswith(s) or rest.startswith(s) for s in stems):
            return True
    return False


def _columns(labels: Sequence[str], stems: Sequence[str], *, exclude: int | None) -> list[int]:
    return [c for c, label in enumerate(labels) if c != exclude and _names(label, stems)]


def find_handle(labels: Sequence[str], handle: str | None = None) -> int:
    """The handle's column: ``handle`` as stored or by match key, else the one label saying
    "handle" (case-insensitive). Raises ``RowingNotApplicable`` naming what was looked for."""
    if handle is not None:
        if handle in labels:
            return list(labels).index(handle)
        keys = match_keys(list(labels))
        key = match_keys([handle])[0]
        if key in keys:
            return keys.index(key)
        raise RowingNotApplicable(
            f"rowing.handle names {handle!r}, which the recording does not have "
            f"(its markers: {', '.join(labels) or 'none'})"
        )
    found = [c for c, label in enumerate(labels) if "handle" in label.casefold()]
    if len(found) == 1:
        return found[0]
    if not found:
        raise RowingNotApplicable(
            "no marker label says 'handle'; name the handle marker in rowing.handle "
            f"(the recording's markers: {', '.join(labels) or 'none'})"
        )
    raise RowingNotApplicable(
        f"{len(found)} marker labels say 'handle' ({', '.join(labels[c] for c in found)}); "
        "name the one to use in rowing.handle"
    )


# --- signals ---------------------------------------------------------------------------


def _smooth(xyz: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, 3)`` gap-bridged and low-passed, and the mask of long or edge gaps."""
    frames = xyz.shape[0]
    present = np.isfinite(xyz).all(axis=1)
    if present.sum() < 2:
        return np.full_like(xyz, np.nan), np.ones(frames, dtype=bool)
    index = np.arange(frames)
    filled = np.stack([np.interp(index, index[present], xyz[present, k]) for k in range(3)], axis=1)
    edges = np.diff(np.concatenate(([0], (~present).astype(np.int8), [0])))
    untrusted = np.zeros(frames, dtype=bool)
    for start, end in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True):
        if end - start > MAX_TRUSTED_GAP_S * rate_hz or start == 0 or end == frames:
            untrusted[start:end] = True
    # Imported here: scipy.signal costs seconds to import, and only rowing needs it.
    from scipy import signal

    nyquist = rate_hz / 2.0
    b, a = signal.butter(2, min(ROWING_CUTOFF_HZ, 0.8 * nyquist) / nyquist)
    if frames > 3 * max(len(a), len(b)):
        filled = signal.filtfilt(b, a, filled, axis=0)
    return np.asarray(filled, dtype=np.float64), untrusted


def _mean_of(
    positions_mm: np.ndarray, columns: Sequence[int], rate_hz: float
) -> tuple[np.ndarray, np.ndarray] | None:
    """The smoothed mean path of ``columns`` and where it is untrusted, or None."""
    if not columns:
        return None
    paths = [_smooth(positions_mm[:, c, :], rate_hz) for c in columns]
    usable = [(p, u) for p, u in paths if np.isfinite(p).all()]
    if not usable:
        return None
    path = np.mean([p for p, _ in usable], axis=0)
    untrusted = np.any([u for _, u in usable], axis=0)
    return path, untrusted


def _principal_axis(xyz: np.ndarray) -> np.ndarray:
    centred = xyz - xyz.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axis: np.ndarray = vectors[:, -1]
    return axis


def _detrended(xyz: np.ndarray) -> np.ndarray:
    t = np.arange(xyz.shape[0], dtype=np.float64)
    design = np.stack([t, np.ones_like(t)], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, xyz, rcond=None)
    detrended: np.ndarray = xyz - design @ coefficients
    return detrended


def _orient(
    axis: np.ndarray,
    handle: np.ndarray,
    feet: tuple[np.ndarray, np.ndarray] | None,
    seat: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, CatchSide]:
    """``axis`` pointing from the catch to the finish, and which rule decided it.

    The two ends of the stroke are the frames in the lowest and highest
    ``END_SHARE`` of the handle's projection; the rule compares the mean
    handle distance to the feet (nearest at the catch) or to the seat
    (farthest at the catch) at the two ends.
    """
    h = handle @ axis
    low_cut, high_cut = np.percentile(h, [100.0 * END_SHARE, 100.0 * (1.0 - END_SHARE)])
    low, high = h <= low_cut, h >= high_cut

    def at_ends(body: np.ndarray) -> tuple[float, float]:
        distance = np.linalg.norm(handle - body, axis=1)
        return float(distance[low].mean()), float(distance[high].mean())

    if feet is not None:
        near_low, near_high = at_ends(feet[0])
        if near_low != near_high:
            # The catch (low end of the oriented axis) is where the feet are nearest.
            return (axis if near_low < near_high else -axis), "feet"
    if seat is not None:
        far_low, far_high = at_ends(seat[0])
        if far_low != far_high:
            return (axis if far_low > far_high else -axis), "seat"
    raise RowingNotApplicable(
        "cannot tell the catch from the finish: the recording has no foot, seat or hip "
        "marker to show where the flywheel is"
    )


def _peak_pct(
    path: np.ndarray,
    untrusted: np.ndarray,
    axis: np.ndarray,
    catch: int,
    finish: int,
    rate_hz: float,
) -> float | None:
    """When the speed of ``path`` along ``axis`` peaks between catch and finish, % of the drive."""
    if finish - catch < 3 or untrusted[catch : finish + 1].any():
        return None
    along = path[catch : finish + 1] @ axis
    speed = np.gradient(along) * rate_hz
    k = int(np.argmax(speed))
    # Parabola through the peak and its neighbours: a sub-frame instant, so a
    # 100 Hz drive of 0.6 s is timed finer than its 1.7 % frames.
    if 0 < k < speed.shape[0] - 1:
        left, mid, right = speed[k - 1], speed[k], speed[k + 1]
        curvature = left - 2.0 * mid + right
        shift = 0.5 * (left - right) / curvature if curvature < 0.0 else 0.0
        k_at = k + float(np.clip(shift, -0.5, 0.5))
    else:
        k_at = float(k)
    return 100.0 * k_at / (finish - catch)


def _mean_sd(values: Sequence[float]) -> MeanSD:
    array = np.asarray(values, dtype=np.float64)
    sd = float(array.std(ddof=1)) if array.size > 1 else 0.0
    return MeanSD(mean=float(array.mean()), sd=sd)


def _cv(values: Sequence[float]) -> float:
    summary = _mean_sd(values)
    return summary.sd / summary.mean if summary.mean != 0.0 else math.nan


def _mean_or_none(values: Sequence[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return float(np.mean(known)) if known else None


# --- strokes ---------------------------------------------------------------------------


def stroke_metrics(
    positions_mm: np.ndarray,
    labels: Sequence[str],
    rate_hz: float,
    handle: str | None = None,
) -> RowingMetrics:
    """Strokes and their coach's numbers from ``(frames, markers, 3)`` positions in mm.

    ``labels``: one per marker column; ``handle``: the handle's label (as stored
    or by match key), or None to take the one label containing "handle". See the
    module docstring for every definition. Raises ``RowingNotApplicable`` when
    there is no handle, no way to tell the catch, or no whole stroke.
    """
    positions = np.asarray(positions_mm, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[1] != len(labels):
        raise ValueError(
            f"positions must be (frames, {len(labels)}, 3) for {len(labels)} labels, "
            f"not {positions.shape}"
        )
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
    column = find_handle(labels, handle)
    label = labels[column]
    raw = positions[:, column, :]
    present = np.isfinite(raw).all(axis=1)
    if present.sum() < 4:
        raise RowingNotApplicable(f"the handle marker '{label}' is missing in almost every frame")

    smooth, untrusted = _smooth(raw, rate_hz)
    axis = _principal_axis(_detrended(smooth[present]))
    travel_mm = float(np.ptp(smooth[present] @ axis))
    if travel_mm < MIN_TRAVEL_MM:
        raise RowingNotApplicable(
            f"no strokes on the handle: '{label}' travels {travel_mm:.1f} mm, "
            f"less than the {MIN_TRAVEL_MM:g} mm of any stroke"
        )
    seat_cols = _columns(labels, _SEAT, exclude=column)
    hip_cols = _columns(labels, _HIP, exclude=column)
    shoulder_cols = _columns(labels, _SHOULDER, exclude=column)
    feet_cols = _columns(labels, _FEET, exclude=column)
    feet = _mean_of(positions, feet_cols, rate_hz)
    seat = _mean_of(positions, seat_cols, rate_hz)
    hip = _mean_of(positions, hip_cols, rate_hz)
    shoulder = _mean_of(positions, shoulder_cols, rate_hz)
    axis, side = _orient(axis, smooth, feet, seat or hip)

    catches = _catches(raw @ axis, label, rate_hz)
    h = smooth @ axis
    speed_m_s = np.linalg.norm(np.gradient(smooth, axis=0), axis=1) * rate_hz / 1000.0
    legs_path = seat or hip
    trunk_base = hip or seat
    arms_path = (smooth, untrusted)

    strokes: list[Stroke] = []
    for catch, next_catch in catches:
        finish = catch + int(np.argmax(h[catch : next_catch + 1]))
        if not catch < finish < next_catch:
            continue
        drive_s = (finish - catch) / rate_hz
        recovery_s = (next_catch - finish) / rate_hz
        legs = None if legs_path is None else _peak_pct(*legs_path, axis, catch, finish, rate_hz)
        trunk = arms = None
        if shoulder is not None and trunk_base is not None:
            relative = (shoulder[0] - trunk_base[0], shoulder[1] | trunk_base[1])
            trunk = _peak_pct(*relative, axis, catch, finish, rate_hz)
        if shoulder is not None:
            relative = (arms_path[0] - shoulder[0], arms_path[1] | shoulder[1])
            arms = _peak_pct(*relative, axis, catch, finish, rate_hz)
        strokes.append(
            Stroke(
                catch_frame=catch,
                finish_frame=finish,
                next_catch_frame=next_catch,
                rate_spm=60.0 * rate_hz / (next_catch - catch),
                drive_s=drive_s,
                recovery_s=recovery_s,
                drive_recovery_ratio=drive_s / recovery_s,
                length_mm=float(h[finish] - h[catch]),
                handle_peak_speed_m_s=float(speed_m_s[catch : finish + 1].max()),
                sequence=StrokeSequence(legs_pct=legs, trunk_pct=trunk, arms_pct=arms),
            )
        )
    if not strokes:
        raise RowingNotApplicable(
            f"found no whole stroke (catch, finish, catch) on the handle marker '{label}'"
        )
    return RowingMetrics(
        handle=label,
        drive_axis=(float(axis[0]), float(axis[1]), float(axis[2])),
        catch_side=side,
        body=BodyMarkers(
            seat=tuple(labels[c] for c in seat_cols),
            hip=tuple(labels[c] for c in hip_cols),
            shoulder=tuple(labels[c] for c in shoulder_cols),
            feet=tuple(labels[c] for c in feet_cols),
        ),
        strokes=len(strokes),
        stroke_rate_spm=_mean_sd([s.rate_spm for s in strokes]),
        drive_s=_mean_sd([s.drive_s for s in strokes]),
        recovery_s=_mean_sd([s.recovery_s for s in strokes]),
        drive_recovery_ratio=_mean_sd([s.drive_recovery_ratio for s in strokes]),
        stroke_length_mm=_mean_sd([s.length_mm for s in strokes]),
        handle_peak_speed_m_s=_mean_sd([s.handle_peak_speed_m_s for s in strokes]),
        sequence=StrokeSequence(
            legs_pct=_mean_or_none([s.sequence.legs_pct for s in strokes]),
            trunk_pct=_mean_or_none([s.sequence.trunk_pct for s in strokes]),
            arms_pct=_mean_or_none([s.sequence.arms_pct for s in strokes]),
        ),
        consistency=Consistency(
            stroke_length_cv=_cv([s.length_mm for s in strokes]),
            drive_s_cv=_cv([s.drive_s for s in strokes]),
        ),
        per_stroke=tuple(strokes),
    )


def _catches(projection_mm: np.ndarray, label: str, rate_hz: float) -> list[tuple[int, int]]:
    """Consecutive catch frames: the cycle finder's minima of the handle along the drive axis.

    The projection goes in as a one-marker recording whose x is ``h(t)``, so
    ``axis="x"`` cuts at its minima, the catches, whatever the lab's axes.
    """
    frames = projection_mm.shape[0]
    along = np.zeros((frames, 1, 3))
    along[:, 0, 0] = projection_mm
    along[~np.isfinite(projection_mm)] = np.nan
    handle_only = Recording(
        positions_mm=along,
        labels=(label,),
        match_keys=match_keys([label]),
        rate_hz=rate_hz,
        first_frame=1,
        units="mm",
    )
    try:
        found = cycles_from_marker(handle_only, marker=label, axis="x")
    except NoCycles as error:
        raise RowingNotApplicable(f"no strokes on the handle: {error.message}") from error
    return [(c.start, c.end) for c in found.cycles]


def stroke_cycles(metrics: RowingMetrics) -> CycleDetection:
    """The strokes as cycles (catch to next catch), for the cycle-by-cycle comparison."""
    return CycleDetection(
        cycles=tuple(Cycle(s.catch_frame, s.next_catch_frame) for s in metrics.per_stroke),
        source="marker",
        detail={
            "marker": metrics.handle,
            "marker_chosen": "rowing",
            "axis": list(metrics.drive_axis),
            "axis_mode": "drive",
            "catch_side": metrics.catch_side,
            "boundaries": len(
                {b for s in metrics.per_stroke for b in (s.catch_frame, s.next_catch_frame)}
            ),
        },
    )


def rowing_from_recording(recording: Recording, handle: str | None = None) -> RowingMetrics:
    """``stroke_metrics`` of a whole ``Recording``."""
    return stroke_metrics(recording.positions_mm, recording.labels, recording.rate_hz, handle)
