"""A refused file is described in terms of the file, never the C++ library's internals."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from services.c3d import ReaderSandbox
from services.c3d.diagnose import file_terms
from services.c3d.errors import UnreadableC3D
from services.c3d.sandbox import FALLBACK_TARGET
from tests.c3d_params import with_float

pytestmark = pytest.mark.timeout(120)

SAMPLE = "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d"
INTERNALS = ("::", "_M_", "std", "vector", "bad_alloc", "Error")


@pytest.fixture(scope="module")
def sandbox() -> ReaderSandbox:
    with ReaderSandbox(timeout_s=20.0, on_timeout=FALLBACK_TARGET) as box:
        yield box  # type: ignore[misc]


@pytest.mark.parametrize(
    ("group", "name", "value", "said"),
    [
        ("POINT", "RATE", float("nan"), "POINT:RATE is NaN"),
        ("POINT", "RATE", float("inf"), "POINT:RATE is inf"),
        ("POINT", "RATE", -50.0, "POINT:RATE is -50"),
    ],
)
def test_an_impossible_layout_parameter_is_named_in_the_message(
    sandbox: ReaderSandbox,
    corpus: Path,
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    group: str,
    name: str,
    value: float,
    said: str,
) -> None:
    bad = tmp_path / "bad.c3d"
    bad.write_bytes(with_float((corpus / SAMPLE).read_bytes(), group, name, value))
    try:
        recording = sandbox.read(bad)
    except UnreadableC3D as refused:
        message = refused.message
        assert said in message, message
        assert not any(word in message for word in INTERNALS), message
    else:
        # A reader that copes (the fallback trusts the header's rate) must say so.
        assert recording.rate_hz == 50.0
        assert recording.warnings


def test_the_reported_nan_rate_no_longer_shows_a_cpp_message(
    sandbox: ReaderSandbox, corpus: Path, tmp_path: Path
) -> None:
    # The review's case: ezc3d fails in std::vector (checked here, directly),
    # and what reaches the client is about POINT:RATE.
    import ezc3d

    bad = tmp_path / "nan_rate.c3d"
    bad.write_bytes(with_float((corpus / SAMPLE).read_bytes(), "POINT", "RATE", float("nan")))
    with pytest.raises(RuntimeError, match="_M_default_append"):
        ezc3d.c3d(str(bad))
    with pytest.raises(UnreadableC3D) as refused:
        sandbox.read(bad)
    assert refused.value.message == (
        "the C3D reader rejected this file: its parameter POINT:RATE is NaN (not a number); "
        "it must be a positive, finite number of frames per second"
    )


@pytest.mark.parametrize(
    "raw",
    [
        "vector::_M_default_append",
        "std::bad_alloc",
        "basic_string::_M_create",
        "vector::_M_range_check: __n (which is 12) >= this->size() (which is 3)",
        "stoi",
        "some::thing::went wrong",
    ],
)
def test_library_internals_become_file_level_descriptions(raw: str) -> None:
    said = file_terms(raw)
    assert not any(word in said for word in ("::", "_M_", "std", "stoi")), said
    assert said != raw


@pytest.mark.parametrize(
    ("raw", "kept"),
    [
        ("File is empty: iostream error", "File is empty"),
        ("the third parameter block is inconsistent second line",
         "the third parameter block is inconsistent second line"),
    ],
)  # fmt: skip
def test_messages_that_speak_of_the_file_are_kept(raw: str, kept: str) -> None:
    assert file_terms(raw) == kept


def test_the_raw_reader_text_stays_in_the_log(
    corpus: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    from services.c3d.load import load_recording

    bad = tmp_path / "nan_rate.c3d"
    bad.write_bytes(with_float((corpus / SAMPLE).read_bytes(), "POINT", "RATE", float("nan")))
    with caplog.at_level(logging.WARNING, logger="services.c3d.load"), pytest.raises(UnreadableC3D):
        load_recording(bad)
    (record,) = [r for r in caplog.records if getattr(r, "event", None) == "c3d.rejected"]
    assert "_M_default_append" in record.ezc3d_error  # type: ignore[attr-defined]
