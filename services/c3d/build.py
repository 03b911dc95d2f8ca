"""Turn what a backend read (``RawC3D``) into a ``Recording``.

Both readers go through here, so labels, units, gaps, set-aside points and events
are interpreted one way whichever reader parsed the bytes.
"""

from __future__ import annotations

import re

import numpy as np

from services.c3d.labels import is_unlabelled, match_keys, strip_prefix
from services.c3d.raw import RawC3D
from services.c3d.recording import Event, FileInfo, Recording, SetAsidePoint, SetAsideReason
from services.c3d.units import mm_per_unit

# POINT parameters that list the labels of model outputs stored as points.
_MODEL_OUTPUTS: dict[str, SetAsideReason] = {
    "ANGLES": "angle",
    "FORCES": "force",
    "MOMENTS": "moment",
    "POWERS": "power",
    "SCALARS": "scalar",
    "REACTIONS": "reaction",
    "MODELED_MARKERS": "modeled_marker",
}

_CONTINUATION = re.compile(r"^LABELS(\d+)$")


def _point_labels(raw: RawC3D, used: int) -> tuple[list[str], list[str]]:
    """The first ``used`` labels of LABELS, LABELS2, LABELS3... and any warnings."""
    warnings: list[str] = []
    labels = list(raw.strings("POINT", "LABELS") or [])
    # Past 255 points labels continue in LABELS2, LABELS3... (numeric order, not
    # dictionary order: LABELS10 comes after LABELS9).
    continued = sorted(
        (int(m.group(1)), name)
        for name in raw.params.get("POINT", {})
        if (m := _CONTINUATION.match(name))
    )
    for _, name in continued:
        labels.extend(raw.strings("POINT", name) or [])
    labels = [label.strip() for label in labels[:used]]
    if len(labels) < used:
        warnings.append(f"POINT:LABELS names {len(labels)} of {used} points; the rest are unnamed")
        labels.extend("" for _ in range(used - len(labels)))
    for i, label in enumerate(labels):
        if not label:
            labels[i] = f"POINT{i + 1}"
    return labels, warnings


def _set_aside_reasons(raw: RawC3D) -> dict[str, SetAsideReason]:
    """Case-folded label (with and without prefix) -> why it is not a marker."""
    reasons: dict[str, SetAsideReason] = {}
    for param, reason in _MODEL_OUTPUTS.items():
        for label in raw.strings("POINT", param) or []:
            label = label.strip().casefold()
            if label:
                reasons.setdefault(label, reason)
                reasons.setdefault(strip_prefix(label)[1], reason)
    return reasons


def _events(raw: RawC3D, rate_hz: float, first_frame: int) -> tuple[Event, ...]:
    times = raw.numbers("EVENT", "TIMES")
    if times is None or times.size < 2:
        return ()
    minutes_seconds = times[: times.size // 2 * 2].reshape(-1, 2)
    labels = raw.strings("EVENT", "LABELS") or []
    contexts = raw.strings("EVENT", "CONTEXTS") or []
    used = raw.first_number("EVENT", "USED")
    count = len(minutes_seconds) if used is None else min(int(used), len(minutes_seconds))
    events = []
    for i in range(count):
        time_s = float(minutes_seconds[i, 0] * 60.0 + minutes_seconds[i, 1])
        # Frame 1 of the capture is at t = 0; the arrays start at first_frame.
        frame = round(time_s * rate_hz) + 1 - first_frame if rate_hz > 0 else 0
        events.append(
            Event(
                label=labels[i].strip() if i < len(labels) else "",
                context=contexts[i].strip() if i < len(contexts) else "",
                time_s=time_s,
                frame=frame,
            )
        )
    return tuple(sorted(events, key=lambda e: (e.time_s, e.context, e.label)))


def _first_string(raw: RawC3D, group: str, name: str) -> str | None:
    values = [v.strip() for v in raw.strings(group, name) or [] if v.strip()]
    return values[0] if values else None


def _info(raw: RawC3D) -> FileInfo:
    subjects = raw.strings("SUBJECTS", "NAMES") or raw.strings("SUBJECT", "NAME") or []
    version = _first_string(raw, "MANUFACTURER", "VERSION_LABEL")
    if version is None and (numbers := raw.numbers("MANUFACTURER", "VERSION")) is not None:
        version = ".".join(str(int(v)) for v in numbers) or None
    return FileInfo(
        processor=raw.processor,
        storage=raw.storage,
        manufacturer=_first_string(raw, "MANUFACTURER", "COMPANY"),
        software=_first_string(raw, "MANUFACTURER", "SOFTWARE"),
        software_version=version,
        subjects=tuple(s.strip() for s in subjects if s.strip()),
        analog_channels=raw.analog_channels,
        analog_rate_hz=raw.analog_rate_hz,
        reader=raw.reader,
        reader_version=raw.reader_version,
    )


def build_recording(raw: RawC3D, *, warnings: list[str] | None = None) -> Recording:
    notes = list(warnings or [])
    stored = raw.points.shape[1]
    used_param = raw.first_number("POINT", "USED")
    used = stored if used_param is None else min(max(int(used_param), 0), stored)

    labels, label_warnings = _point_labels(raw, used)
    notes.extend(label_warnings)

    reasons = _set_aside_reasons(raw)
    marker_columns: list[int] = []
    set_aside: list[SetAsidePoint] = []
    for column, label in enumerate(labels):
        folded = label.casefold()
        reason = reasons.get(folded) or reasons.get(strip_prefix(folded)[1])
        if reason is None and is_unlabelled(label):
            reason = "unlabelled"
        if reason is None:
            marker_columns.append(column)
        else:
            set_aside.append(SetAsidePoint(label=label, reason=reason))

    units = _first_string(raw, "POINT", "UNITS") or ""
    positions = raw.points[:, marker_columns, :]
    if marker_columns:
        factor, unit_warning = mm_per_unit(units)
        if unit_warning:
            notes.append(unit_warning)
        positions = positions * factor if factor != 1.0 else positions.copy()
        # Some systems (Qualisys, BTS, ...) write an occluded marker as exactly
        # (0, 0, 0) instead of flagging a negative residual.
        positions[(positions == 0.0).all(axis=2)] = np.nan
    positions = np.ascontiguousarray(positions, dtype=np.float64)

    rate_hz = raw.rate_hz
    param_rate = raw.first_number("POINT", "RATE")
    if param_rate is not None and rate_hz > 0 and abs(param_rate - rate_hz) > 1e-3 * rate_hz:
        notes.append(
            f"POINT:RATE ({param_rate:g} Hz) disagrees with the header ({rate_hz:g} Hz); "
            "the header's rate is used"
        )
    if rate_hz <= 0 and len(positions):
        notes.append("the file declares no point rate; times cannot be computed")

    marker_labels = tuple(labels[c] for c in marker_columns)
    return Recording(
        positions_mm=positions,
        labels=marker_labels,
        match_keys=match_keys(marker_labels),
        rate_hz=rate_hz,
        first_frame=raw.first_frame,
        units=units,
        events=_events(raw, rate_hz, raw.first_frame),
        set_aside=tuple(set_aside),
        info=_info(raw),
        warnings=tuple(notes),
    )
