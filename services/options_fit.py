"""Whether a comparison's options can apply to the two stored recordings.

Checked when the comparison is requested, against what is stored with each
recording (its marker labels, frame count and rate), so that options that
cannot work are a 422 naming the field at once, not a failed comparison later:
a label neither recording has, a window that keeps fewer than 2 frames (past
the end of the recording), a low-pass cutoff at or above the Nyquist
frequency of the rate the filter runs at. What only the run can know (a cycle
detection that finds nothing, say) stays ``options_not_applicable``.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Collection
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from services.analysis.selection import unknown_labels
from services.db.models import RecordingRow
from services.errors import FieldError
from services.options import ComparisonOptionsV2, WindowOptions


@dataclass(frozen=True, slots=True)
class StoredRecording:
    """What the request-time checks know of a recording without reading its arrays."""

    markers: list[str]
    frames: int
    rate_hz: float


def stored_recordings(
    *, session: Session, tenant_id: uuid.UUID, recording_ids: Collection[uuid.UUID]
) -> dict[uuid.UUID, StoredRecording]:
    """The tenant's recordings among ``recording_ids`` (the missing ones are absent)."""
    query = select(
        RecordingRow.id, RecordingRow.markers, RecordingRow.frames, RecordingRow.rate_hz
    ).where(RecordingRow.tenant_id == tenant_id, RecordingRow.id.in_(set(recording_ids)))
    return {
        row.id: StoredRecording(list(row.markers), int(row.frames), float(row.rate_hz))
        for row in session.execute(query)
    }


def kept_frames(window: WindowOptions, frames: int, rate_hz: float) -> tuple[int, int]:
    """``[start, stop)`` of the frames a window keeps, as ``selection.apply_window`` cuts them."""
    start = 0 if window.start_s is None else math.ceil(window.start_s * rate_hz - 1e-9)
    stop = frames if window.end_s is None else math.floor(window.end_s * rate_hz + 1e-9) + 1
    return start, min(stop, frames)


def _window_problems(
    window: WindowOptions, recording: StoredRecording, role: str
) -> list[FieldError]:
    if window.start_s is None and window.end_s is None:
        return []  # no window: a short recording is the run's to judge, not an option's fault
    start, stop = kept_frames(window, recording.frames, recording.rate_hz)
    if start < recording.frames and stop - start >= 2:
        return []
    rate = recording.rate_hz
    duration = f"{recording.frames / rate:.3f} s: {recording.frames} frames at {rate:g} Hz"
    if start >= recording.frames:
        return [
            FieldError(
                f"window.{role}.start_s",
                f"starts at {window.start_s:g} s, past the end of the {role} ({duration})",
            )
        ]
    return [
        FieldError(
            f"window.{role}",
            f"keeps {max(stop - start, 0)} of the {role}'s frames, fewer than 2 ({duration})",
        )
    ]


def _lowpass_problems(
    options: ComparisonOptionsV2, reference: StoredRecording, candidate: StoredRecording
) -> list[FieldError]:
    low = options.preprocess.lowpass
    if low is None:
        return []
    # The candidate is filtered after it is resampled to the reference's rate.
    resampled = options.preprocess.resample and not math.isclose(
        candidate.rate_hz, reference.rate_hz, rel_tol=1e-9
    )
    rates = {"reference": reference.rate_hz}
    rates["candidate"] = reference.rate_hz if resampled else candidate.rate_hz
    for role, rate in rates.items():
        if low.cutoff_hz >= rate / 2:
            return [
                FieldError(
                    "preprocess.lowpass.cutoff_hz",
                    f"{low.cutoff_hz:g} Hz is not below the {role}'s Nyquist frequency "
                    f"({rate / 2:g} Hz at {rate:g} Hz)",
                )
            ]
    return []


def needs_recordings(options: ComparisonOptionsV2) -> bool:
    """Whether ``option_problems`` could find anything: the options name a marker, cut a
    window or filter. Any other options fit every pair, and the request needs no read
    of the recordings (the INSERT checks that they exist).
    """
    windows = (options.window.reference, options.window.candidate)
    cut = any(w.start_s is not None or w.end_s is not None for w in windows)
    return cut or options.preprocess.lowpass is not None or bool(unknown_labels(options, (), ()))


def option_problems(
    options: ComparisonOptionsV2, reference: StoredRecording, candidate: StoredRecording
) -> list[FieldError]:
    """Every way ``options`` cannot apply to this pair, as fields to name in a 422 (or none)."""
    problems = unknown_labels(options, reference.markers, candidate.markers)
    problems += _window_problems(options.window.reference, reference, "reference")
    problems += _window_problems(options.window.candidate, candidate, "candidate")
    problems += _lowpass_problems(options, reference, candidate)
    return problems
