"""The C3D header, decoded for each processor type, and the truncation rule.

Expected values come from INDEX.tsv or are computed here from the raw bytes,
independently of ``services.c3d.header``.
"""

from __future__ import annotations

import csv
import dataclasses
import random
import struct
from pathlib import Path

import pytest

from services.c3d.errors import NotC3D, TruncatedC3D, UnsupportedC3D
from services.c3d.header import Header, check_complete, parse_header, read_header

SAMPLE01_PC = "kineticstoolkit/data/c3d_test_suite/Sample01"
SAMPLE01_SGI = "btkdata/Input/C3DSamples/c3d.org/sample01"
VARIANTS = {  # one trial written by each processor type, as integers and as floats
    f"{SAMPLE01_PC}/Eb015pi.c3d": ("intel", "integer"),
    f"{SAMPLE01_PC}/Eb015pr.c3d": ("intel", "float"),
    f"{SAMPLE01_PC}/Eb015vi.c3d": ("dec", "integer"),
    f"{SAMPLE01_PC}/Eb015vr.c3d": ("dec", "float"),
    f"{SAMPLE01_SGI}/Eb015si.c3d": ("mips", "integer"),
    f"{SAMPLE01_SGI}/Eb015sr.c3d": ("mips", "float"),
}
VICON = "ezc3d-testFiles/Vicon.c3d"
# Header and POINT:FRAMES declare 1149 frames; the file stores 29 (7 blocks of
# header and parameters, then exactly 29 frames of 54 float points).
CUT_IN_THE_CORPUS = "ezc3d-testFiles/Optotrak.c3d"
NOT_C3D_IN_THE_CORPUS = {
    "btkdata/Input/C3DSamples/others/Empty.c3d",
    "neurokin/neurokin/test_data/runway03@c6afe6c7.c3d",  # a Git LFS pointer
}
UNSUPPORTED_IN_THE_CORPUS = {"c3dio/examples/simple.c3d"}  # processor byte 0


def _index(corpus: Path) -> dict[str, dict[str, str]]:
    with (corpus / "INDEX.tsv").open(newline="") as f:
        return {row["path"]: row for row in csv.DictReader(f, delimiter="\t")}


def _leading_int(text: str) -> int:
    return int(text.split()[0])  # "450 (py-c3d)" -> 450


def _expected_truncation(data: bytes, size: int) -> str:
    """The message for ``data`` cut to ``size`` bytes, from the C3D manual's layout."""
    processor = data[(data[0] - 1) * 512 + 3]
    order = ">" if processor == 86 else "<"
    words = struct.unpack(f"{order}256H", data[:512])
    points, analog, first, last, data_start = words[1], words[2], words[3], words[4], words[8]
    # Words 7-8 hold the scale factor; its sign bit is in byte 15 (Intel),
    # 13 (DEC, whose 16-bit halves are swapped) or 12 (MIPS, big-endian).
    float_storage = data[{84: 15, 85: 13, 86: 12}[processor]] & 0x80
    frame_bytes = (4 * points + analog) * (4 if float_storage else 2)
    declared = last - first + 1
    held = (size - (data_start - 1) * 512) // frame_bytes
    return f"truncated: header declares {declared} frames, data holds {held}"


def _cut(corpus: Path, relative: str, tmp_path: Path, size: int) -> Path:
    cut = tmp_path / Path(relative).name
    cut.write_bytes((corpus / relative).read_bytes()[:size])
    return cut


@pytest.mark.parametrize("relative", sorted(VARIANTS))
def test_each_processor_type_decodes_to_the_indexed_counts(corpus: Path, relative: str) -> None:
    row = _index(corpus)[relative]
    header = read_header(corpus / relative)
    assert (header.processor, header.storage) == VARIANTS[relative]
    assert header.frames == _leading_int(row["frames"]) == 450
    assert header.points == int(row["points"]) == 26
    assert header.rate_hz == pytest.approx(float(row["point_rate_hz"]))
    # The six files are one trial: integers and floats share the scale's size.
    assert abs(header.scale) == pytest.approx(1 / 12, rel=1e-5)
    assert header.analog_per_frame == 64
    assert header.analog_samples_per_channel == 4


def test_parameter_section_may_start_after_block_2(corpus: Path) -> None:
    moved = read_header(corpus / "kineticstoolkit/data/c3d_test_suite/Sample08/TESTBPI.c3d")
    plain = read_header(corpus / "kineticstoolkit/data/c3d_test_suite/Sample08/TESTAPI.c3d")
    assert (moved.parameter_block, plain.parameter_block) == (11, 2)
    assert dataclasses.replace(moved, parameter_block=2, data_start=plain.data_start) == plain


def test_frame_numbers_above_32767_are_unsigned(corpus: Path) -> None:
    head = bytearray((corpus / VICON).read_bytes()[:1024])
    head[8:10] = struct.pack("<H", 40000)  # word 5, the last frame
    assert parse_header(bytes(head)).frames == 40000


@pytest.mark.parametrize(
    "relative", [VICON, f"{SAMPLE01_PC}/Eb015vi.c3d", f"{SAMPLE01_SGI}/Eb015sr.c3d"]
)
def test_file_cut_in_half_is_truncated(corpus: Path, tmp_path: Path, relative: str) -> None:
    data = (corpus / relative).read_bytes()
    cut = _cut(corpus, relative, tmp_path, len(data) // 2)
    with pytest.raises(TruncatedC3D) as raised:
        check_complete(read_header(cut), file_size=cut.stat().st_size, point_frames=None)
    assert str(raised.value) == _expected_truncation(data, len(data) // 2)


def test_every_cut_inside_the_data_section_is_caught(corpus: Path) -> None:
    rng = random.Random(20261213)
    for relative in [VICON, f"{SAMPLE01_PC}/Eb015vi.c3d", "ezc3d-testFiles/Kistler.c3d"]:
        data = (corpus / relative).read_bytes()
        header = read_header(corpus / relative)
        start = (header.data_start - 1) * 512
        end = start + header.frames * (4 * header.points + header.analog_per_frame) * (
            header.sample_bytes
        )
        for size in [start, end - 1, *(rng.randrange(start, end) for _ in range(50))]:
            with pytest.raises(TruncatedC3D, match=_expected_truncation(data, size)):
                check_complete(header, file_size=size, point_frames=header.frames)


def test_no_complete_file_of_the_corpus_trips_the_rule(corpus: Path) -> None:
    # With the header alone; test_reader.py covers the parameters that ezc3d reads.
    tripped = []
    for path in sorted(p for p in corpus.rglob("*") if p.suffix.lower() == ".c3d"):
        relative = path.relative_to(corpus).as_posix()
        if relative in NOT_C3D_IN_THE_CORPUS | UNSUPPORTED_IN_THE_CORPUS:
            continue
        try:
            check_complete(read_header(path), file_size=path.stat().st_size, point_frames=None)
        except TruncatedC3D:
            tripped.append(relative)
    assert tripped == [CUT_IN_THE_CORPUS]


def test_corpus_file_cut_by_its_publisher_is_truncated(corpus: Path) -> None:
    path = corpus / CUT_IN_THE_CORPUS
    with pytest.raises(TruncatedC3D, match="declares 1149 frames, data holds 29"):
        # ezc3d rewrites POINT:FRAMES to the 29 frames it could read.
        check_complete(read_header(path), file_size=path.stat().st_size, point_frames=29)


@pytest.mark.parametrize(
    ("relative", "parameters"),
    [
        # POINT:USED says 12, the header 11; only 11 gives smooth trajectories
        # and fits the file. ezc3d, reading 12, reports POINT:FRAMES = 145.
        (
            "c3dio/tests/c3d_org_samples/sample_27/kyowadengyo.c3d",
            {"point_frames": 145, "point_used": 12, "analog_per_frame": 24},
        ),
        # POINT:USED and POINT:FRAMES are 0; the header's 40 points fit the file.
        (
            "btkdata/Input/C3DSamples/c3d.org/sample20/phasespace_sample.c3d",
            {"point_frames": 0, "point_used": 0, "data_start": 0},
        ),
        # Word 3 holds the channel count (16); the data has 16 x 7 per frame.
        (
            "btkdata/Input/C3DSamples/c3d.org/sample24/MotionMonitorC3D.c3d",
            {"point_frames": 840, "point_used": 8, "analog_per_frame": 112},
        ),
        # ANALOG:USED is 0 and POINT:DATA_START too; the header's 6 analog
        # samples per frame fit the file.
        (
            "btkdata/Input/C3DSamples/c3d.org/sample28/dynamic.C3D",
            {"point_frames": 296, "point_used": 34, "data_start": 0, "analog_per_frame": 0},
        ),
        # Analog only.
        ("ezc3d-testFiles/Kistler.c3d", {"point_frames": 3969, "point_used": 0}),
        ("btkdata/Input/C3DSamples/others/1123x01EMG.c3d", {"point_frames": 4564}),
        # Neither points nor analog samples in the data section.
        ("ezc3d-testFiles/C3DRotationExample.c3d", {"point_frames": 340, "point_used": 0}),
        # First frame 0.
        ("ezc3d-testFiles/read_NOTworking2.c3d", {"point_frames": 670, "data_start": 0}),
    ],
)
def test_complete_files_with_inconsistent_parameters_pass(
    corpus: Path, relative: str, parameters: dict[str, int]
) -> None:
    path = corpus / relative
    check_complete(read_header(path), file_size=path.stat().st_size, **parameters)


def test_motion_monitor_cut_is_caught_with_its_analog_parameters(corpus: Path) -> None:
    path = corpus / "btkdata/Input/C3DSamples/c3d.org/sample24/MotionMonitorC3D.c3d"
    header = read_header(path)
    with pytest.raises(TruncatedC3D, match="declares 840 frames, data holds 839"):
        check_complete(
            header, file_size=path.stat().st_size - 100, point_frames=839, analog_per_frame=112
        )


def test_analog_only_file_cut_in_half_is_truncated(corpus: Path, tmp_path: Path) -> None:
    data = (corpus / "ezc3d-testFiles/Kistler.c3d").read_bytes()
    cut = _cut(corpus, "ezc3d-testFiles/Kistler.c3d", tmp_path, len(data) // 2)
    with pytest.raises(TruncatedC3D) as raised:
        check_complete(read_header(cut), file_size=cut.stat().st_size, point_frames=None)
    assert str(raised.value) == _expected_truncation(data, len(data) // 2)


def _header(*, first_frame: int = 1, last_frame: int = 1000, data_start: int = 10) -> Header:
    return Header(
        parameter_block=2,
        points=10,
        analog_per_frame=0,
        first_frame=first_frame,
        last_frame=last_frame,
        scale=-1.0,
        data_start=data_start,
        analog_samples_per_channel=0,
        rate_hz=100.0,
        processor="intel",
    )


def _size(header: Header, frames: int) -> int:
    return (header.data_start - 1) * 512 + frames * 4 * header.points * header.sample_bytes


def test_point_frames_beyond_the_header_s_16_bits_is_the_declared_count() -> None:
    header = _header(last_frame=70000 - 65536)  # the header's last frame wrapped
    check_complete(header, file_size=_size(header, 70000), point_frames=70000)
    with pytest.raises(TruncatedC3D, match="declares 70000 frames, data holds 60000"):
        check_complete(header, file_size=_size(header, 60000), point_frames=70000)


def test_negative_point_frames_is_read_as_unsigned() -> None:
    # 40000 frames from frame 30000: the header's last frame wrapped to 4463,
    # and POINT:FRAMES, a signed 16-bit INT, reads as 40000 - 65536.
    header = _header(first_frame=30000, last_frame=(30000 + 40000 - 1) % 65536)
    check_complete(header, file_size=_size(header, 40000), point_frames=40000 - 65536)
    with pytest.raises(TruncatedC3D, match="declares 40000 frames, data holds 100"):
        check_complete(header, file_size=_size(header, 100), point_frames=40000 - 65536)


def test_point_frames_the_header_could_hold_does_not_override_it(corpus: Path) -> None:
    # Dance.c3d's POINT:FRAMES says 500; its header and its data say 499.
    path = corpus / "btkdata/Input/C3DSamples/c3d.org/sample13/Dance.c3d"
    check_complete(read_header(path), file_size=path.stat().st_size, point_frames=500)


def test_point_data_start_is_used_only_where_the_header_s_is_impossible() -> None:
    header = _header(data_start=2)  # inside the parameter section
    check_complete(
        header, file_size=_size(_header(data_start=10), 1000), point_frames=None, data_start=10
    )
    with pytest.raises(TruncatedC3D):
        check_complete(
            header,
            file_size=_size(_header(data_start=10), 1000) - 1,
            point_frames=None,
            data_start=10,
        )


@pytest.mark.parametrize(
    "head",
    [
        b"",
        b"C",
        b"hello, this is not a motion capture file\n" * 20,
        bytes([2]) + random.Random(0).randbytes(2047).replace(b"P", b"Q"),
    ],
)
def test_bytes_that_do_not_start_like_c3d_are_not_c3d(head: bytes) -> None:
    with pytest.raises(NotC3D, match="not a C3D file"):
        parse_header(head)


def test_empty_file_and_lfs_pointer_are_not_c3d(corpus: Path, tmp_path: Path) -> None:
    empty = tmp_path / "empty.c3d"
    empty.write_bytes(b"")
    with pytest.raises(NotC3D, match="empty"):
        read_header(empty)
    for relative in NOT_C3D_IN_THE_CORPUS:
        with pytest.raises(NotC3D):
            read_header(corpus / relative)


def test_file_ending_before_its_parameter_section_is_truncated(
    corpus: Path, tmp_path: Path
) -> None:
    with pytest.raises(TruncatedC3D):
        read_header(_cut(corpus, VICON, tmp_path, 300))
    moved = "kineticstoolkit/data/c3d_test_suite/Sample08/TESTBPI.c3d"  # parameters at block 11
    with pytest.raises(TruncatedC3D):
        read_header(_cut(corpus, moved, tmp_path, 3000))


def test_unknown_processor_type_is_unsupported(corpus: Path) -> None:
    head = bytearray((corpus / VICON).read_bytes()[:1024])
    head[512 + 3] = 87
    with pytest.raises(UnsupportedC3D, match="processor type 87"):
        parse_header(bytes(head))
    for relative in UNSUPPORTED_IN_THE_CORPUS:
        with pytest.raises(UnsupportedC3D):
            read_header(corpus / relative)
