"""A recording as an ``.npz``: parsed once at upload, loaded by every comparison.

Two entries: ``positions_mm`` (float64, ``(frames, markers, 3)``) and
``metadata``, the UTF-8 JSON of every other field of the ``Recording`` with a
``format_version``. Loading never unpickles (``allow_pickle=False``): the bytes
come from storage, and storage is not a place to trust with code.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from typing import Any, Final

import numpy as np

from services.c3d.recording import Event, FileInfo, Recording, SetAsidePoint

FORMAT_VERSION: Final = 1
_ENTRIES: Final = frozenset({"positions_mm", "metadata"})


class ArraysFormatError(ValueError):
    """The bytes are not a recording's arrays in a format this code reads."""


def recording_to_npz(recording: Recording) -> bytes:
    """Every field of ``recording``, as the bytes of an uncompressed ``.npz``.

    Uncompressed: loading is the hot path of a comparison, and trajectories
    compress poorly enough that zlib would cost more time than it saves space.
    """
    metadata = {
        "format_version": FORMAT_VERSION,
        "labels": list(recording.labels),
        "match_keys": list(recording.match_keys),
        "rate_hz": float(recording.rate_hz),
        "first_frame": int(recording.first_frame),
        "units": recording.units,
        "events": [[e.label, e.context, float(e.time_s), int(e.frame)] for e in recording.events],
        "set_aside": [[p.label, p.reason] for p in recording.set_aside],
        "info": dataclasses.asdict(recording.info),
        "warnings": list(recording.warnings),
    }
    # json writes floats by repr, which reads back to the same double; NaN and
    # infinities (a broken rate) are written as JSON's extension and read back too.
    encoded = json.dumps(metadata, ensure_ascii=False).encode()
    buffer = io.BytesIO()
    np.savez(
        buffer,
        positions_mm=np.ascontiguousarray(recording.positions_mm, dtype=np.float64),
        metadata=np.frombuffer(encoded, dtype=np.uint8),
    )
    return buffer.getvalue()


def recording_from_npz(data: bytes) -> Recording:
    """The recording ``recording_to_npz`` wrote; raises ``ArraysFormatError`` otherwise."""
    try:
        loaded = np.load(io.BytesIO(data), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise ArraysFormatError("not an .npz archive")
        with loaded as npz:
            if set(npz.files) != _ENTRIES:
                raise ArraysFormatError(f"unexpected entries {sorted(npz.files)}")
            positions = npz["positions_mm"]
            metadata = json.loads(npz["metadata"].tobytes())
    except ArraysFormatError:
        raise
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as exc:
        # json.JSONDecodeError and numpy's refusal to unpickle are ValueErrors.
        raise ArraysFormatError(f"not a recording's arrays: {exc}") from exc
    if not isinstance(metadata, dict) or metadata.get("format_version") != FORMAT_VERSION:
        found = metadata.get("format_version") if isinstance(metadata, dict) else None
        raise ArraysFormatError(
            f"arrays format version {found!r}, this code reads version {FORMAT_VERSION}"
        )
    try:
        recording = _recording(positions, metadata)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArraysFormatError(f"malformed recording metadata: {exc!r}") from exc
    shape = positions.shape
    if positions.dtype != np.float64 or len(shape) != 3 or shape[2] != 3:
        raise ArraysFormatError(f"positions_mm is {positions.dtype} {shape}, not (f, m, 3) f8")
    if not shape[1] == len(recording.labels) == len(recording.match_keys):
        raise ArraysFormatError(f"{shape[1]} marker columns but {len(recording.labels)} labels")
    return recording


def _recording(positions: np.ndarray, metadata: dict[str, Any]) -> Recording:
    info = dict(metadata["info"])
    info["subjects"] = tuple(info["subjects"])
    return Recording(
        positions_mm=positions,
        labels=tuple(metadata["labels"]),
        match_keys=tuple(metadata["match_keys"]),
        rate_hz=metadata["rate_hz"],
        first_frame=metadata["first_frame"],
        units=metadata["units"],
        events=tuple(
            Event(label=label, context=context, time_s=time_s, frame=frame)
            for label, context, time_s, frame in metadata["events"]
        ),
        set_aside=tuple(
            SetAsidePoint(label=label, reason=reason) for label, reason in metadata["set_aside"]
        ),
        info=FileInfo(**info),
        warnings=tuple(metadata["warnings"]),
    )
