"""Parsed arrays round-trip every field of a recording exactly."""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

import numpy as np
import pytest

from services.c3d import ReaderSandbox, Recording
from services.c3d.arrays import ArraysFormatError, recording_from_npz, recording_to_npz
from tests.reading import SAMPLE01, SYDNEY, WALKING

FILES = [
    f"{SAMPLE01}/Eb015pi.c3d",  # integer storage, gaps
    f"{SYDNEY}/S4-AMGait03.c3d",  # Vicon: events, model outputs set aside, subjects
    f"{WALKING}/Walking_Hybrid_1_3.c3d",
    "btkdata/Input/C3DSamples/c3d.org/sample01/Eb015sr.c3d",  # MIPS: the fallback reader, warnings
]


def _assert_identical(a: Recording, b: Recording) -> None:
    for field in dataclasses.fields(Recording):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name == "positions_mm":
            # Bytes, not values: NaN gaps included, and float64 throughout.
            assert (y.dtype, y.shape, y.tobytes()) == (x.dtype, x.shape, x.tobytes())
        else:
            same = y == x or (x != x and y != y)  # NaN, the only value unequal to itself
            assert type(y) is type(x) and same, field.name


@pytest.mark.parametrize("relative", FILES)
def test_real_recordings_round_trip_exactly(
    corpus: Path, sandbox: ReaderSandbox, relative: str
) -> None:
    recording = sandbox.read(corpus / relative)
    _assert_identical(recording, recording_from_npz(recording_to_npz(recording)))


def test_the_round_trip_keeps_what_real_files_rarely_have() -> None:
    rng = np.random.default_rng(0)
    positions = rng.normal(size=(7, 2, 3))
    positions[3, 1] = np.nan
    recording = Recording(
        positions_mm=positions,
        labels=("Ä:LASI", "LASI"),
        match_keys=("lasi", "lasi#2"),
        rate_hz=float("nan"),
        first_frame=12,
        units="",
        warnings=("POINT:UNITS is missing; read as mm",),
    )
    _assert_identical(recording, recording_from_npz(recording_to_npz(recording)))
    empty = dataclasses.replace(recording, positions_mm=np.empty((0, 2, 3)), rate_hz=100.0)
    _assert_identical(empty, recording_from_npz(recording_to_npz(empty)))


def test_another_format_version_is_refused(corpus: Path, sandbox: ReaderSandbox) -> None:
    data = recording_to_npz(sandbox.read(corpus / FILES[0]))
    with np.load(io.BytesIO(data)) as npz:
        positions, metadata = npz["positions_mm"], npz["metadata"].tobytes()
    buffer = io.BytesIO()
    newer = metadata.replace(b'"format_version": 1', b'"format_version": 2')
    np.savez(buffer, positions_mm=positions, metadata=np.frombuffer(newer, dtype=np.uint8))

    with pytest.raises(ArraysFormatError, match="version 2"):
        recording_from_npz(buffer.getvalue())


def test_bytes_that_are_not_arrays_or_hold_objects_are_refused() -> None:
    with pytest.raises(ArraysFormatError):
        recording_from_npz(b"not an npz")
    buffer = io.BytesIO()
    np.savez(buffer, positions_mm=np.array([{"a": 1}], dtype=object), metadata=np.zeros(1))
    with pytest.raises(ArraysFormatError):
        recording_from_npz(buffer.getvalue())
