"""The curves of a comparison: the bulky arrays kept out of the result JSON.

Each recording's mean cycle per marker (cycles mode, after spatial alignment:
what was compared), the full DTW path, each rowing stroke's own values, and
each marker's SPM statistic curve over the cycle (the ``spm`` option).
Stored once per result as an ``.npz`` (``numpy.savez``, no pickles; float32
coordinates, plenty for 0.01 mm; the strokes' few numbers as float64) under
``curves_key(comparison_id, algorithm_version)``; served by
``GET /v1/comparisons/{id}/curves`` as JSON, or as the stored bytes with
``?format=npz``.
"""

from __future__ import annotations

import io
import math
import uuid
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from services.results.model import CurvesInfo

FORMAT_VERSION: Final = 1
# The columns of ``rowing_strokes_*`` (``services.analysis.rowing.Stroke``): frames
# index the recording as compared (after its window and resampling).
STROKE_COLUMNS: Final = (
    "catch_frame",
    "finish_frame",
    "next_catch_frame",
    "rate_spm",
    "drive_s",
    "recovery_s",
    "drive_recovery_ratio",
    "length_mm",
    "handle_peak_speed_m_s",
    "legs_pct",
    "trunk_pct",
    "arms_pct",
)
CURVES_PREFIX: Final = "curves/"
_JSON_DECIMALS: Final = 2  # mm: the float32 blob holds 0.01 mm at a few metres
# T² and t are dimensionless; 4 decimals is below what float32 holds of a few hundred.
_STATISTIC_DECIMALS: Final = 4


class CurvesFormatError(ValueError):
    """Bytes that are not a curves blob this version reads."""


def curves_key(comparison_id: uuid.UUID, algorithm_version: str) -> str:
    """Where the curves of one result are stored: one blob per comparison and algorithm."""
    return f"{CURVES_PREFIX}{comparison_id}/{algorithm_version}.npz"


@dataclass(frozen=True, slots=True, eq=False)
class Curves:
    """``mean_cycle_*``: ``(points, M, 3)`` float32 mm, NaN = no cycle had the sample,
    markers as ``labels`` (the result's ``per_marker`` order); ``dtw_path``: ``(L, 2)``
    int32, (reference frame, candidate frame) pairs from the windows' first frames;
    ``rowing_strokes_*``: ``(strokes, len(STROKE_COLUMNS))`` float64, NaN = not measured;
    ``spm_statistic``: float32, ``(M, points)`` Hotelling's T² or ``(M, points, 3)`` t per
    axis (``services.analysis.spm.SpmResult.curves``), NaN = not tested.

    A key added later (``spm_statistic``) is simply absent from older blobs: the
    format is still 1, and every blob of it reads.
    """

    labels: tuple[str, ...]
    mean_cycle_reference: np.ndarray | None = None
    mean_cycle_candidate: np.ndarray | None = None
    dtw_path: np.ndarray | None = None
    rowing_strokes_reference: np.ndarray | None = None
    rowing_strokes_candidate: np.ndarray | None = None
    spm_statistic: np.ndarray | None = None

    @property
    def empty(self) -> bool:
        return (
            self.mean_cycle_reference is None
            and self.dtw_path is None
            and self.rowing_strokes_reference is None
            and self.spm_statistic is None
        )

    def info(self) -> CurvesInfo:
        return CurvesInfo(
            mean_cycle=self.mean_cycle_reference is not None,
            dtw_path=self.dtw_path is not None,
            rowing_strokes=self.rowing_strokes_reference is not None,
            spm_statistic=self.spm_statistic is not None,
        )

    def to_bytes(self) -> bytes:
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array([FORMAT_VERSION], dtype=np.int32),
            "labels": np.array(self.labels, dtype=np.str_),
        }
        if self.mean_cycle_reference is not None and self.mean_cycle_candidate is not None:
            arrays["mean_cycle_reference"] = self.mean_cycle_reference.astype(np.float32)
            arrays["mean_cycle_candidate"] = self.mean_cycle_candidate.astype(np.float32)
        if self.dtw_path is not None:
            arrays["dtw_path"] = self.dtw_path.astype(np.int32)
        if self.rowing_strokes_reference is not None and self.rowing_strokes_candidate is not None:
            # float64: a handful of numbers per stroke, kept as computed.
            arrays["rowing_strokes_reference"] = self.rowing_strokes_reference.astype(np.float64)
            arrays["rowing_strokes_candidate"] = self.rowing_strokes_candidate.astype(np.float64)
        if self.spm_statistic is not None:
            arrays["spm_statistic"] = self.spm_statistic.astype(np.float32)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **arrays)  # type: ignore[arg-type]
        return buffer.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> Curves:
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as found:
                version = int(found["format_version"][0])
                if version != FORMAT_VERSION:
                    raise CurvesFormatError(f"curves format {version}, not {FORMAT_VERSION}")
                names = set(found.files)
                return cls(
                    labels=tuple(str(label) for label in found["labels"]),
                    mean_cycle_reference=found["mean_cycle_reference"]
                    if "mean_cycle_reference" in names
                    else None,
                    mean_cycle_candidate=found["mean_cycle_candidate"]
                    if "mean_cycle_candidate" in names
                    else None,
                    dtw_path=found["dtw_path"] if "dtw_path" in names else None,
                    rowing_strokes_reference=found["rowing_strokes_reference"]
                    if "rowing_strokes_reference" in names
                    else None,
                    rowing_strokes_candidate=found["rowing_strokes_candidate"]
                    if "rowing_strokes_candidate" in names
                    else None,
                    spm_statistic=found["spm_statistic"] if "spm_statistic" in names else None,
                )
        except (OSError, KeyError, ValueError) as exc:
            if isinstance(exc, CurvesFormatError):
                raise
            raise CurvesFormatError(f"not a curves blob: {exc}") from None

    def mean_cycle(self, role: str, label: str) -> np.ndarray | None:
        """``(points, 3)`` float64 of one marker's mean cycle in one recording, or None."""
        stack = self.mean_cycle_reference if role == "reference" else self.mean_cycle_candidate
        if stack is None or label not in self.labels:
            return None
        return np.asarray(stack[:, self.labels.index(label)], dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        """The JSON form served by the curves endpoint (coordinates to 0.01 mm, NaN as null)."""
        found: dict[str, Any] = {
            "labels": list(self.labels),
            "mean_cycle": None,
            "dtw_path": None,
            "rowing_strokes": None,
            "spm_statistic": None,
        }
        if self.mean_cycle_reference is not None and self.mean_cycle_candidate is not None:
            found["mean_cycle"] = {
                "points": int(self.mean_cycle_reference.shape[0]),
                "reference": _by_label(self.mean_cycle_reference, self.labels),
                "candidate": _by_label(self.mean_cycle_candidate, self.labels),
            }
        if self.dtw_path is not None:
            found["dtw_path"] = {
                "reference_frames": self.dtw_path[:, 0].tolist(),
                "candidate_frames": self.dtw_path[:, 1].tolist(),
            }
        if self.rowing_strokes_reference is not None and self.rowing_strokes_candidate is not None:
            found["rowing_strokes"] = {
                "reference": _by_column(self.rowing_strokes_reference),
                "candidate": _by_column(self.rowing_strokes_candidate),
            }
        if self.spm_statistic is not None:
            found["spm_statistic"] = self.statistic_json()
        return found

    def statistic_json(self) -> dict[str, Any] | None:
        """Each marker's SPM statistic by label: ``T2`` a list over the points, ``t`` a list
        of ``[x, y, z]`` per point; null where not tested."""
        if self.spm_statistic is None:
            return None
        stack = np.round(np.asarray(self.spm_statistic, dtype=np.float64), _STATISTIC_DECIMALS)
        per_axis = stack.ndim == 3
        by_label: dict[str, Any] = {}
        for m, label in enumerate(self.labels):
            values = stack[m].tolist()
            if per_axis:
                by_label[label] = [[v if v == v else None for v in point] for point in values]
            else:
                by_label[label] = [v if v == v else None for v in values]
        return {
            "statistic": "t" if per_axis else "T2",
            "points": int(stack.shape[1]),
            "markers": by_label,
        }

    def strokes(self, role: str) -> dict[str, list[float | None]] | None:
        """One recording's rowing strokes, column name -> one value per stroke, or None."""
        table = (
            self.rowing_strokes_reference
            if role == "reference"
            else (self.rowing_strokes_candidate)
        )
        return None if table is None else _by_column(table)


def _by_column(table: np.ndarray) -> dict[str, list[float | None]]:
    values = np.asarray(table, dtype=np.float64).reshape(-1, len(STROKE_COLUMNS))
    return {
        name: [float(v) if math.isfinite(v) else None for v in values[:, k]]
        for k, name in enumerate(STROKE_COLUMNS)
    }


def _by_label(stack: np.ndarray, labels: tuple[str, ...]) -> dict[str, list[list[float | None]]]:
    rounded = np.round(stack.astype(np.float64), _JSON_DECIMALS)
    return {
        label: [[v if v == v else None for v in point] for point in rounded[:, m].tolist()]
        for m, label in enumerate(labels)
    }
