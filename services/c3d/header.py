"""The C3D binary header, and the rule that rejects files cut short.

ezc3d quietly returns whatever frames it found when a file ends early, so a
truncated upload would otherwise be compared as if it were a shorter movement.
:func:`check_complete` compares what the file declares with what its data
section can physically hold and raises :class:`TruncatedC3D` when they differ.

Layout (C3D manual, "The C3D header"): block 1 is 256 16-bit words, numbered
from 1 here as in the manual. The processor type, which fixes the byte order
and the float format of everything else, is not in the header but in byte 4 of
the parameter section.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from .errors import NotC3D, TruncatedC3D, UnreadableC3D, UnsupportedC3D

BLOCK_BYTES = 512
C3D_KEY = 0x50
PARAMETER_PREAMBLE_BYTES = 4
_WORD_MAX = 0xFFFF

Processor = Literal["intel", "dec", "mips"]
Storage = Literal["integer", "float"]

_PROCESSORS: dict[int, Processor] = {84: "intel", 85: "dec", 86: "mips"}


@dataclass(frozen=True, slots=True)
class Header:
    """What block 1 of a C3D file declares, decoded for its processor type."""

    parameter_block: int  # 1-based block where the parameter section starts
    points: int  # word 2: 3D points stored per frame
    analog_per_frame: int  # word 3: analog samples per 3D frame, all channels together
    first_frame: int  # word 4, 1-based
    last_frame: int  # word 5; 16 bits, so it wraps on captures longer than 65535 frames
    scale: float  # words 7-8; its sign selects the storage
    data_start: int  # word 9: 1-based block where the 3D/analog data starts
    analog_samples_per_channel: int  # word 10: samples per channel per 3D frame
    rate_hz: float  # words 11-12
    processor: Processor

    @property
    def storage(self) -> Storage:
        return "float" if self.scale < 0 else "integer"

    @property
    def sample_bytes(self) -> int:
        return 4 if self.storage == "float" else 2

    @property
    def frames(self) -> int:
        """Frames the header declares (0 when last < first)."""
        return max(self.last_frame - self.first_frame + 1, 0)


def _dec_float(raw: bytes) -> float:
    # DEC VAX F-float: the two 16-bit halves are swapped relative to IEEE and
    # the exponent bias is larger by 2, hence the division by 4.
    value: float = struct.unpack("<f", bytes((raw[2], raw[3], raw[0], raw[1])))[0]
    return value / 4


def _float_reader(processor: Processor) -> Callable[[bytes], float]:
    if processor == "dec":
        return _dec_float
    fmt = ">f" if processor == "mips" else "<f"
    return lambda raw: float(struct.unpack(fmt, raw)[0])


def header_bytes_needed(first_block: bytes) -> int:
    """How many leading bytes :func:`parse_header` needs, given at least 2 of them."""
    return max(first_block[0] - 1, 1) * BLOCK_BYTES + PARAMETER_PREAMBLE_BYTES


def parse_header(head: bytes) -> Header:
    """Decode the header from the start of a file.

    ``head`` is the file's first bytes, up to at least the 4-byte preamble of
    the parameter section (:func:`header_bytes_needed`). Raises
    :class:`NotC3D` when the key byte is wrong, :class:`TruncatedC3D` when the
    bytes end before the parameter preamble, :class:`UnsupportedC3D` for an
    unknown processor type.
    """
    if not head:
        raise NotC3D("not a C3D file: the file is empty")
    if len(head) < 2 or head[1] != C3D_KEY:
        raise NotC3D("not a C3D file: its second byte is not the C3D key 0x50")
    parameter_block = head[0]
    if parameter_block < 2:
        raise UnreadableC3D(
            f"corrupt header: the parameter section is said to start at block {parameter_block}"
        )
    needed = header_bytes_needed(head)
    if len(head) < needed:
        raise TruncatedC3D(
            f"truncated: the file ends at byte {len(head)}, before its parameter section"
        )
    processor_byte = head[needed - 1]
    processor = _PROCESSORS.get(processor_byte)
    if processor is None:
        raise UnsupportedC3D(f"unsupported processor type {processor_byte} (expected 84, 85, 86)")

    words = struct.unpack(">256H" if processor == "mips" else "<256H", head[:BLOCK_BYTES])
    read_float = _float_reader(processor)
    return Header(
        parameter_block=parameter_block,
        points=words[1],
        analog_per_frame=words[2],
        first_frame=words[3],
        last_frame=words[4],
        scale=read_float(head[12:16]),
        data_start=words[8],
        analog_samples_per_channel=words[9],
        rate_hz=read_float(head[20:24]),
        processor=processor,
    )


def read_header(path: str | os.PathLike[str]) -> Header:
    """Read and decode the header of the file at ``path`` (a few hundred bytes)."""
    with open(path, "rb") as f:
        head = f.read(BLOCK_BYTES)
        if len(head) >= 2 and head[1] == C3D_KEY:
            head += f.read(max(header_bytes_needed(head) - len(head), 0))
    return parse_header(head)


def _positive(value: int | None) -> int | None:
    """A count read from a parameter, or None where it says nothing usable.

    ezc3d exposes INT parameters as signed int16, so counts above 32767 come
    back negative and mean ``value + 65536``. Zero is treated as unset: writers
    that omit a group leave zeros behind (sample28/dynamic.C3D has ANALOG:USED
    = 0 while its header and its size say 6 analog samples per frame).
    """
    if value is None:
        return None
    if -32768 <= value < 0:
        value += _WORD_MAX + 1
    return value if value > 0 else None


def check_complete(
    header: Header,
    *,
    file_size: int,
    point_frames: int | None,
    point_used: int | None = None,
    data_start: int | None = None,
    analog_per_frame: int | None = None,
) -> None:
    """Raise :class:`TruncatedC3D` when the data section is shorter than declared.

    ``held = floor((file_size - (data_start - 1) * 512) / bytes_per_frame)``
    with ``bytes_per_frame = (4 * points + analog) * sample_bytes``; the file
    is truncated when ``held`` is less than the declared frame count.

    Which source wins, field by field. The judge is the corpus in
    ../shared/c3d: no complete file trips the rule and every cut inside the
    data section of its files is caught. (ezc3d-testFiles/Optotrak.c3d does
    trip it, rightly: its header and its POINT:FRAMES declare 1149 frames and
    it stores 29.)

    * frames: the header's ``last - first + 1``, unless POINT:FRAMES
      (``point_frames``) ends past frame 65535, which the header's 16-bit last
      frame cannot hold: then POINT:FRAMES. Otherwise a disagreeing
      POINT:FRAMES is ignored. ezc3d rewrites it to the number of frames it
      managed to read, so its value after a load says nothing about the file;
      and some writers store one frame too many (sample13/Dance.c3d and
      golfswing.c3d: POINT:FRAMES 500 and 515, header and data 499 and 514).
    * points: header word 2; POINT:USED (``point_used``) only when word 2 is 0.
      Word 2 describes the binary layout; where the two differ in the corpus
      the parameter is the wrong one (kyowadengyo.c3d: header 11, POINT:USED 12,
      and only 11 gives continuous trajectories; phasespace_sample.c3d:
      header 40, POINT:USED 0, and the size fits 40).
    * analog samples per 3D frame, all channels together: ``analog_per_frame``
      (ANALOG:USED times analog samples per channel per 3D frame), else header
      word 3. MotionMonitorC3D.c3d stores only its channel count (16) in word 3
      but 112 samples per frame in its data: without this parameter, cuts in
      the last two thirds of its data go unnoticed.
    * data start: header word 9, which is where ezc3d seeks to read the data;
      POINT:DATA_START (``data_start``) only when word 9 does not point past
      the parameter section. Many writers leave POINT:DATA_START at 0 or 1.

    A parameter of 0 counts as unset (see :func:`_positive`). A file with
    neither points nor analog samples, or with no frames, has nothing to check.
    """
    declared = header.frames
    parameter_frames = _positive(point_frames)
    if parameter_frames is not None and header.first_frame + parameter_frames - 1 > _WORD_MAX:
        declared = parameter_frames
    points = header.points or _positive(point_used) or 0
    analog = _positive(analog_per_frame) or header.analog_per_frame
    start_block = header.data_start
    parameter_start = _positive(data_start)
    if start_block <= header.parameter_block and parameter_start is not None:
        start_block = parameter_start

    frame_bytes = (4 * points + analog) * header.sample_bytes
    if frame_bytes == 0 or declared == 0:
        return
    data_bytes = max(file_size - (start_block - 1) * BLOCK_BYTES, 0)
    held = data_bytes // frame_bytes
    if held < declared:
        raise TruncatedC3D(f"truncated: header declares {declared} frames, data holds {held}")
