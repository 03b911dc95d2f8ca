"""Every file of the corpus loads or gives a typed error, in bounded time.

This is also the proof that the truncation rule spares intact files: the only
file it rejects is one whose own header shows the data stops early.
"""

from __future__ import annotations

import csv
import json
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from services.c3d import ReaderSandbox, Recording
from services.c3d.errors import C3DError
from services.c3d.sandbox import FALLBACK_TARGET

TIMEOUT_S = 10.0
# Its header and POINT:FRAMES declare 1149 frames of 54 float points; the
# 28640-byte file holds 29 of them and part of a 30th (checked below).
TRULY_TRUNCATED = {"ezc3d-testFiles/Optotrak.c3d"}
# Header word 2 says 11 points per frame, POINT:USED 12: ezc3d strides by 12
# and misreads every frame after the first; the fallback reader refuses it.
MISREAD_BY_EZC3D = {"c3dio/tests/c3d_org_samples/sample_27/kyowadengyo.c3d"}


def _c3d_files(corpus: Path) -> list[Path]:
    return sorted(p for p in corpus.rglob("*") if p.is_file() and p.suffix.lower() == ".c3d")


@pytest.fixture(scope="module")
def sweep(corpus: Path, report: Callable[[str], None]) -> Iterator[dict[str, Recording | C3DError]]:
    outcomes: dict[str, Recording | C3DError] = {}
    started = time.perf_counter()
    with ReaderSandbox(timeout_s=TIMEOUT_S, on_timeout=FALLBACK_TARGET) as sandbox:
        for path in _c3d_files(corpus):
            begun = time.perf_counter()
            try:
                outcomes[path.relative_to(corpus).as_posix()] = sandbox.read(path)
            except C3DError as error:
                outcomes[path.relative_to(corpus).as_posix()] = error
            # Generous: a timeout, then the fallback reader's own timeout.
            assert time.perf_counter() - begun < 2 * TIMEOUT_S + 5, path
    counts = Counter("loaded" if isinstance(o, Recording) else o.code for o in outcomes.values())
    summary = {"files": len(outcomes), "seconds": round(time.perf_counter() - started, 1)}
    report("corpus sweep: " + json.dumps({**summary, **counts}))
    yield outcomes


def test_every_file_loads_or_gives_a_typed_error(corpus: Path, sweep: dict) -> None:
    assert len(sweep) == len(_c3d_files(corpus)) > 150
    for name, outcome in sweep.items():
        assert isinstance(outcome, Recording | C3DError), name
        if isinstance(outcome, C3DError):
            assert outcome.message and "Traceback" not in outcome.message, name


def test_files_ezc3d_reads_strictly_still_load(corpus: Path, sweep: dict) -> None:
    with open(corpus / "INDEX.tsv", newline="") as f:
        rows = {r["path"]: r for r in csv.DictReader(f, delimiter="\t")}
    strict = {p for p, r in rows.items() if r["loads_ezc3d"] == "strict"}
    failed = {
        p: sweep[p].message
        for p in strict - TRULY_TRUNCATED - MISREAD_BY_EZC3D
        if not isinstance(sweep[p], Recording)
    }
    assert failed == {}


def test_only_files_that_are_really_short_are_rejected_as_truncated(
    corpus: Path, sweep: dict
) -> None:
    truncated = {p for p, o in sweep.items() if isinstance(o, C3DError) and o.code == "truncated"}
    assert truncated == TRULY_TRUNCATED


def test_optotrak_sample_holds_fewer_frames_than_it_declares(corpus: Path, sweep: dict) -> None:
    data = (corpus / "ezc3d-testFiles/Optotrak.c3d").read_bytes()
    points, analog, first, last = struct.unpack("<4H", data[2:10])
    (scale,) = struct.unpack("<f", data[12:16])
    (data_start,) = struct.unpack("<H", data[16:18])
    assert scale < 0  # float storage: 4 bytes per value
    per_frame = (4 * points + analog) * 4
    held = (len(data) - (data_start - 1) * 512) // per_frame
    declared = last - first + 1
    assert (declared, held) == (1149, 29)
    error = sweep["ezc3d-testFiles/Optotrak.c3d"]
    assert isinstance(error, C3DError)
    assert error.message == f"truncated: header declares {declared} frames, data holds {held}"


def test_the_file_that_hangs_ezc3d_gives_a_typed_error(sweep: dict) -> None:
    outcome = sweep["btkdata/Input/C3DSamples/c3d.org/sample18/bad_parameter_section.c3d"]
    assert isinstance(outcome, C3DError)


def test_the_file_ezc3d_is_too_slow_for_is_read_by_the_fallback(sweep: dict) -> None:
    outcome = sweep["btkdata/Input/C3DSamples/c3d.org/sample22/BKINtechnologies.c3d"]
    assert isinstance(outcome, Recording)
    assert outcome.info.reader == "c3d"
    assert outcome.frames == 5065 and outcome.markers == 2


def test_a_file_whose_header_and_parameters_disagree_on_the_layout_is_refused(
    sweep: dict,
) -> None:
    (name,) = MISREAD_BY_EZC3D
    outcome = sweep[name]
    assert isinstance(outcome, C3DError) and outcome.code == "unreadable"
    assert "12 points" in outcome.message and "the header 11" in outcome.message
