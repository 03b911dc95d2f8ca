"""Write marker trajectories to a real C3D file through ezc3d.

Used to make test fixtures and synthetic recordings; the files are what any
C3D reader (ours included) would get from a capture system: float storage,
POINT:UNITS as asked, missing samples flagged with residual -1, events in the
EVENT group.

What ezc3d 1.7.2 lets us set, and what it does not:

* The header's first frame: yes, through ``c["header"]["points"]["first_frame"]``,
  which ezc3d holds 0-based and writes as that + 1 (the 1-based number stored in
  the file). It is a 16-bit word, so it must be at most 65535.
* More than 65535 frames: no. ezc3d silently keeps only the first 65535
  (POINT:FRAMES is a 16-bit integer), so we refuse instead of losing data.
* Zero frames: no (ezc3d divides by the frame count when writing).
* Storage is always float (POINT:SCALE -1) and the processor Intel.
"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path

import ezc3d
import numpy as np

from services.c3d.recording import Event

# Stored value = millimetres / this.
_MM_PER_UNIT = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
_MAX_FRAMES = 65535


def _version() -> str:
    try:
        return metadata.version("c3dsim")
    except metadata.PackageNotFoundError:
        return "unknown"


DEFAULT_MANUFACTURER = ("c3dsim", "c3dsim synth", _version())


class C3DWriteError(ValueError):
    """The arguments cannot be written as a C3D file (shape, units, limits)."""


def write_c3d(
    path: str | os.PathLike[str],
    positions_mm: np.ndarray,
    labels: Sequence[str],
    rate_hz: float,
    *,
    units: str = "mm",
    first_frame: int = 1,
    events: Sequence[Event] = (),
    subjects: Sequence[str] = (),
    manufacturer: tuple[str, str, str] | None = DEFAULT_MANUFACTURER,
) -> None:
    """Write ``positions_mm`` (frames, markers, 3), millimetres, NaN = missing, to ``path``.

    ``units`` is what the file declares in POINT:UNITS; the stored values are
    converted to it ("m" stores metres). A sample with NaN on any axis is written
    as missing: coordinates 0 and residual -1. Events are stored by their
    ``time_s`` (minutes and seconds in EVENT:TIMES); their ``frame`` is ignored.
    ``manufacturer`` is (company, software, version label), ``None`` to omit it.

    The file is written next to ``path`` and renamed into place, so a failed
    write never leaves a partial file under the final name.
    """
    positions = np.asarray(positions_mm, dtype=np.float64)
    _check(positions, labels, rate_hz, units, first_frame)
    frames, markers, _ = positions.shape

    missing = np.asarray(np.isnan(positions).any(axis=2))  # (frames, markers)
    stored = np.where(missing[:, :, None], 0.0, positions / _MM_PER_UNIT[units])

    c = ezc3d.c3d()
    point = c["parameters"]["POINT"]
    point["RATE"]["value"] = [float(rate_hz)]
    point["LABELS"]["value"] = [str(label) for label in labels]
    point["UNITS"]["value"] = [units]
    # ezc3d wants (4, markers, frames) with the homogeneous 1 in the last row.
    data = np.ones((4, markers, frames))
    data[:3] = np.transpose(stored, (2, 1, 0))
    c["data"]["points"] = data
    c["data"]["meta_points"]["residuals"] = np.where(missing.T, -1.0, 0.0)[None, :, :]
    c["header"]["points"]["first_frame"] = first_frame - 1

    if events:
        _add_events(c, events)
    if subjects:
        c.add_parameter("SUBJECTS", "USED", len(subjects))
        c.add_parameter("SUBJECTS", "NAMES", [str(s) for s in subjects])
    if manufacturer is not None:
        company, software, version = manufacturer
        c.add_parameter("MANUFACTURER", "COMPANY", [company])
        c.add_parameter("MANUFACTURER", "SOFTWARE", [software])
        c.add_parameter("MANUFACTURER", "VERSION_LABEL", [version])

    _write_atomically(c, Path(path))


def _check(
    positions: np.ndarray, labels: Sequence[str], rate_hz: float, units: str, first_frame: int
) -> None:
    if positions.ndim != 3 or positions.shape[2] != 3:
        raise C3DWriteError(f"positions must be (frames, markers, 3), got {positions.shape}")
    frames, markers, _ = positions.shape
    if frames == 0 or markers == 0:
        raise C3DWriteError("a C3D file needs at least one frame and one marker")
    if frames > _MAX_FRAMES:
        raise C3DWriteError(f"C3D stores at most {_MAX_FRAMES} frames, got {frames}")
    if len(labels) != markers:
        raise C3DWriteError(f"{len(labels)} labels for {markers} markers")
    if np.isinf(positions).any():
        raise C3DWriteError("positions contain infinite values")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise C3DWriteError(f"rate must be a positive number of Hz, got {rate_hz}")
    if units not in _MM_PER_UNIT:
        raise C3DWriteError(f"units must be one of {sorted(_MM_PER_UNIT)}, got {units!r}")
    if not 1 <= first_frame <= _MAX_FRAMES:
        raise C3DWriteError(f"first frame must be within 1..{_MAX_FRAMES}, got {first_frame}")


def _add_events(c: ezc3d.c3d, events: Sequence[Event]) -> None:
    times = np.empty((2, len(events)))
    for i, event in enumerate(events):
        if not math.isfinite(event.time_s):
            raise C3DWriteError(f"event {event.label!r} has no finite time")
        minutes = math.floor(event.time_s / 60.0) if event.time_s >= 0 else 0
        times[:, i] = (minutes, event.time_s - 60.0 * minutes)
    c.add_parameter("EVENT", "USED", len(events))
    c.add_parameter("EVENT", "CONTEXTS", [e.context for e in events])
    c.add_parameter("EVENT", "LABELS", [e.label for e in events])
    c.add_parameter("EVENT", "DESCRIPTIONS", ["" for _ in events])
    c.add_parameter("EVENT", "TIMES", times)


def _write_atomically(c: ezc3d.c3d, path: Path) -> None:
    # A private folder beside the target: ezc3d creates the file itself (normal
    # permissions), and the name inside ends with ".c3d" because ezc3d appends
    # that to any path not ending with it. The rename gives the caller's name.
    folder = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    tmp = folder / "partial.c3d"
    try:
        c.write(str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
        folder.rmdir()
