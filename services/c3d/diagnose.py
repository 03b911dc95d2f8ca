"""Saying what is wrong with a file a reader refused, in terms of the file.

ezc3d is C++: when a file's parameters are corrupt it often fails inside the
standard library, and its message names that (``vector::_M_default_append``
for a POINT:RATE of NaN, ``std::bad_alloc`` for an impossible size). Such a
text means nothing to the person who uploaded the file. So, when a reader
refuses a file, we look at the parameters that decide its layout ourselves
(a bounded, pure-Python walk of the parameter section) and name the first
that is impossible; failing that, the library's text is translated into what
it says about the file. The raw text goes to the log, never to the client.
"""

from __future__ import annotations

import math
import os
import re
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Final

from .header import BLOCK_BYTES, PARAMETER_PREAMBLE_BYTES, Header, _float_reader

REJECTED: Final = "the C3D reader rejected this file: "
# The parameter section is at most 255 blocks (its block count is one byte).
_MAX_SECTION_BYTES: Final = 255 * BLOCK_BYTES


@dataclass(frozen=True, slots=True)
class _Param:
    group: str
    name: str
    element_bytes: int  # -1 text, 1 byte, 2 int16, 4 float
    dims: tuple[int, ...]
    value: bytes


def _walk(section: bytes, processor: str) -> Iterator[_Param]:
    """Every parameter of a parameter section, stopping quietly where it breaks."""
    int16 = ">h" if processor == "mips" else "<h"
    groups: dict[int, str] = {}
    found: list[tuple[int, str, int, tuple[int, ...], bytes]] = []
    pos = PARAMETER_PREAMBLE_BYTES
    for _ in range(10_000):  # a section holds a few hundred entries
        if pos + 2 > len(section):
            break
        nchars, gid = struct.unpack_from("bb", section, pos)
        if nchars == 0:
            break
        name_end = pos + 2 + abs(nchars)
        if name_end + 2 > len(section):
            break
        name = section[pos + 2 : name_end].decode("latin-1").strip().upper()
        (offset,) = struct.unpack_from(int16, section, name_end)
        if gid < 0:
            groups[-gid] = name
        elif gid > 0 and name_end + 4 <= len(section):
            element_bytes, ndims = struct.unpack_from("bB", section, name_end + 2)
            dims = tuple(section[name_end + 4 : name_end + 4 + ndims])
            start = name_end + 4 + ndims
            count = math.prod(dims) if dims else 1
            value = section[start : start + abs(element_bytes) * count]
            found.append((gid, name, element_bytes, dims, value))
        if offset <= 0:
            break
        pos = name_end + offset
    for gid, name, element_bytes, dims, value in found:
        yield _Param(groups.get(gid, ""), name, element_bytes, dims, value)


def _numbers(param: _Param, read_float: Callable[[bytes], float], int16: str) -> list[float]:
    size = param.element_bytes
    if size == 4:
        return [read_float(param.value[i : i + 4]) for i in range(0, len(param.value) - 3, 4)]
    if size == 2:
        whole = param.value[: len(param.value) // 2 * 2]
        return [float(v) for (v,) in struct.iter_unpack(int16, whole)]
    if size == 1:
        return [float(b) for b in param.value]
    return []


def _describe(value: float) -> str:
    return "NaN (not a number)" if math.isnan(value) else f"{value:g}"


# (group, name): what the value must be, and the test it must pass.
_RULES: Final[dict[tuple[str, str], tuple[str, Callable[[float], bool]]]] = {
    ("POINT", "RATE"): ("a positive, finite number of frames per second", lambda v: v > 0),
    ("ANALOG", "RATE"): ("a positive, finite number of samples per second", lambda v: v > 0),
    ("POINT", "SCALE"): ("a finite, non-zero scale factor", lambda v: v != 0),
    ("POINT", "USED"): ("a count of points (0 or more)", lambda v: v >= 0),
    ("ANALOG", "USED"): ("a count of analog channels (0 or more)", lambda v: v >= 0),
    ("POINT", "DATA_START"): ("the block where the data starts (2 or more)", lambda v: v >= 2),
}


def parameter_problem(path: str | os.PathLike[str], header: Header) -> str | None:
    """The first layout parameter whose value is impossible, said for a person; or None."""
    start = (header.parameter_block - 1) * BLOCK_BYTES
    try:
        with open(path, "rb") as handle:
            handle.seek(start)
            section = handle.read(_MAX_SECTION_BYTES)
    except OSError:
        return None
    read_float = _float_reader(header.processor)
    int16 = ">h" if header.processor == "mips" else "<h"
    for param in _walk(section, header.processor):
        rule = _RULES.get((param.group, param.name))
        if rule is None:
            continue
        expected, ok = rule
        for value in _numbers(param, read_float, int16)[:1]:
            if not math.isfinite(value) or not ok(value):
                return (
                    f"its parameter {param.group}:{param.name} is {_describe(value)}; "
                    f"it must be {expected}"
                )
    if not math.isfinite(header.rate_hz) or header.rate_hz <= 0:
        return f"its header gives a frame rate of {_describe(header.rate_hz)} per second"
    return None


# What a library's internal failure says about the file it was reading.
_INTERNALS: Final[tuple[tuple[re.Pattern[str], str], ...]] = tuple(
    (re.compile(pattern, re.IGNORECASE), meaning)
    for pattern, meaning in (
        (r"bad_alloc|bad_array_new_length|_M_default_append|vector::reserve|_M_fill_insert"
         r"|length_error|cannot create std::vector|array is too big|Unable to allocate"
         r"|cannot allocate",
         "the sizes it declares (frames, points, channels or a parameter's dimensions) are "
         "impossible"),
        (r"unpack requires a buffer|buffer is smaller than requested",
         "a parameter or the data runs past the end of the file"),
        (r"basic_string|_M_create|_M_replace|substr", "a text parameter is corrupt"),
        (r"\bsto(i|l|d|f)\b|invalid_argument", "a parameter holds a value of the wrong kind"),
        (r"out_of_range|vector::_M_range_check|index out of range",
         "a parameter or the data refers to something past its end"),
    )
)  # fmt: skip
# Text that names code rather than the file: C++ scopes, mangled names, Python tracebacks.
_LOOKS_INTERNAL: Final = re.compile(r"::|_M_|std::|\bat 0x|Traceback|\.cpp\b|\.py\b|line \d+")


def file_terms(message: str) -> str:
    """``message`` from a reader, as what it says about the file.

    A message that already speaks of the file (ezc3d's "File is empty",
    a reader's own sentence) is kept; one that names library internals is
    replaced by what it means for the file.
    """
    for pattern, meaning in _INTERNALS:
        if pattern.search(message):
            return meaning
    if _LOOKS_INTERNAL.search(message):
        return "its contents are corrupt in a way the reader cannot name"
    # ezc3d appends its stream's state to every I/O error.
    return message.removesuffix(": iostream error").strip()


def rejection(path: str | os.PathLike[str], header: Header | None, reader_message: str) -> str:
    """The message for a file no reader could read."""
    found = None if header is None else parameter_problem(path, header)
    return f"{REJECTED}{found or file_terms(reader_message)}"
