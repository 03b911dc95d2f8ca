"""The in-memory form of one C3D recording, independent of the reader used.

Conventions (also stated in the README):

* ``positions_mm`` has shape ``(frames, markers, 3)``, float64, millimetres,
  axes in the file's lab frame; a missing sample is NaN in all three axes.
* ``first_frame`` is the header's 1-based number of the first stored frame.
* An event's ``time_s`` is EVENT:TIMES as stored (minutes * 60 + seconds, from
  the start of capture, where frame 1 is at t = 0). Its ``frame`` indexes the
  arrays here: ``round(time_s * rate_hz) + 1 - first_frame``, so 0 is the first
  stored frame. It is ``None``-free but may fall outside ``[0, frames)`` when
  the event lies outside the stored part of the capture.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

SetAsideReason = Literal[
    "angle",
    "force",
    "moment",
    "power",
    "scalar",
    "reaction",
    "modeled_marker",
    "unlabelled",
    "model_point",  # a segment frame or centre of mass among the markers (the analysis' choice)
]


@dataclass(frozen=True, slots=True)
class Event:
    label: str
    context: str
    time_s: float
    frame: int


@dataclass(frozen=True, slots=True)
class SetAsidePoint:
    """A point stored in POINT that is not a marker position (model output, unlabelled)."""

    label: str
    reason: SetAsideReason


@dataclass(frozen=True, slots=True)
class FileInfo:
    """What the file says about itself beyond the trajectories."""

    processor: str  # "intel" | "dec" | "mips"
    storage: str  # "integer" | "float"
    manufacturer: str | None = None
    software: str | None = None
    software_version: str | None = None
    subjects: tuple[str, ...] = ()
    analog_channels: int = 0
    analog_rate_hz: float = 0.0
    reader: str = "ezc3d"
    reader_version: str = ""


@dataclass(frozen=True, slots=True, eq=False)
class Recording:
    """Marker trajectories of one C3D file, in millimetres, gaps as NaN."""

    positions_mm: np.ndarray  # (frames, markers, 3) float64
    labels: tuple[str, ...]  # as stored (trimmed), one per marker column
    match_keys: tuple[str, ...]  # normalised labels used to pair markers across files
    rate_hz: float
    first_frame: int
    units: str  # POINT:UNITS as declared ("" when missing)
    events: tuple[Event, ...] = ()
    set_aside: tuple[SetAsidePoint, ...] = ()
    info: FileInfo = field(default_factory=lambda: FileInfo(processor="intel", storage="float"))
    warnings: tuple[str, ...] = ()

    @property
    def frames(self) -> int:
        return int(self.positions_mm.shape[0])

    @property
    def markers(self) -> int:
        return int(self.positions_mm.shape[1])

    def missing_per_marker(self) -> np.ndarray:
        """Frames in which each marker is missing, shape ``(markers,)``."""
        missing: np.ndarray = np.isnan(self.positions_mm).any(axis=2).sum(axis=0)
        return missing

    def summary(self) -> dict[str, Any]:
        """A JSON-ready description of what was read (no trajectories)."""
        missing = self.missing_per_marker()
        return {
            "frames": self.frames,
            "rate_hz": self.rate_hz,
            "first_frame": self.first_frame,
            "units": self.units,
            "markers": [
                {"label": label, "missing_frames": int(m)}
                for label, m in zip(self.labels, missing, strict=True)
            ],
            "events": [
                {"label": e.label, "context": e.context, "time_s": e.time_s, "frame": e.frame}
                for e in self.events
            ],
            "set_aside": [{"label": p.label, "reason": p.reason} for p in self.set_aside],
            "info": {
                "processor": self.info.processor,
                "storage": self.info.storage,
                "manufacturer": self.info.manufacturer,
                "software": self.info.software,
                "software_version": self.info.software_version,
                "subjects": list(self.info.subjects),
                "analog_channels": self.info.analog_channels,
                "analog_rate_hz": self.info.analog_rate_hz,
                "reader": self.info.reader,
                "reader_version": self.info.reader_version,
            },
            "warnings": list(self.warnings),
        }
