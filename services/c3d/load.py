"""Read one C3D file into a ``Recording``, in this process.

This is what runs inside the sandbox (``sandbox.py``); call ``read_c3d`` from
there rather than this directly on untrusted files, since ezc3d can crash or
hang the calling process on corrupted input.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable

from services.c3d import ezc3d_backend, pyc3d_backend
from services.c3d.build import build_recording
from services.c3d.diagnose import file_terms, rejection
from services.c3d.errors import C3DError, ReaderOutOfMemory, UnreadableC3D, UnsupportedC3D
from services.c3d.header import BLOCK_BYTES, Header, check_complete, read_header
from services.c3d.raw import RawC3D
from services.c3d.recording import Recording

log = logging.getLogger(__name__)


def _declared(raw: RawC3D, group: str, name: str) -> int | None:
    value = raw.first_number(group, name)
    return None if value is None else int(value)


def _analog_per_frame(raw: RawC3D) -> int | None:
    """Analog samples per point frame, all channels, as the parameters declare them."""
    channels = raw.first_number("ANALOG", "USED")
    analog_rate = raw.first_number("ANALOG", "RATE")
    point_rate = raw.first_number("POINT", "RATE")
    if not channels or not analog_rate or not point_rate:
        return None
    return int(channels) * round(analog_rate / point_rate)


def _ezc3d_misreads(raw: RawC3D, header: Header, file_size: int) -> str | None:
    """Why ezc3d stepped through the data with the wrong frame size, or None.

    ezc3d strides by POINT:USED points and ANALOG:USED x (analog rate / point
    rate) samples per frame; the header's words 2 and 3 may say otherwise (BTS
    files with ANALOG:USED 0 but 6 analog samples per frame). When only the
    header's layout fills the data section, every frame after the first was
    read from the wrong offset: trajectories jump by metres between frames.
    """
    points = _declared(raw, "POINT", "USED")
    analog = _analog_per_frame(raw) or 0
    if points is None or header.frames == 0:
        return None
    theirs = (4 * points + analog) * header.sample_bytes
    ours = (4 * header.points + header.analog_per_frame) * header.sample_bytes
    available = file_size - (header.data_start - 1) * BLOCK_BYTES

    def fills(stride: int) -> bool:
        return stride > 0 and 0 <= available - header.frames * stride < BLOCK_BYTES

    if theirs == ours or not fills(ours) or fills(theirs):
        return None
    return (
        f"its parameters give {points} points and {analog} analog samples per frame, "
        f"the header {header.points} and {header.analog_per_frame}, and only the header's "
        "layout fits the data"
    )


def _read_raw(path: str | os.PathLike[str], header: Header) -> tuple[RawC3D, list[str]]:
    try:
        raw, warnings = ezc3d_backend.read_raw(
            path, processor=header.processor, storage=header.storage
        )
    except (C3DError, MemoryError):
        raise
    except Exception as primary:
        # ezc3d refuses some valid files (SGI/MIPS byte order, a float OFFSET,
        # a duplicated parameter), and on some non-standard ones it allocates
        # until the sandbox's memory limit stops it (std::bad_alloc through
        # SWIG; a 0.6 MB BKIN export). The pure-Python reader handles those.
        reason = str(primary).split("\n")[0].strip() or type(primary).__name__
        return _read_fallback(path, header, reason, out_of_memory="bad_alloc" in str(primary))
    misread = _ezc3d_misreads(raw, header, os.path.getsize(path))
    if misread is None:
        return raw, warnings
    # The pure-Python reader follows the header's layout.
    return _read_fallback(path, header, misread, out_of_memory=False)


def _read_fallback(
    path: str | os.PathLike[str], header: Header, reason: str, *, out_of_memory: bool
) -> tuple[RawC3D, list[str]]:
    log.info(
        "ezc3d cannot read the file; trying the fallback reader",
        extra={"event": "c3d.fallback", "path": os.fspath(path), "ezc3d_error": reason},
    )
    try:
        raw, notes = pyc3d_backend.read_raw(
            path, processor=header.processor, storage=header.storage
        )
    except Exception as fallback:
        detail = f"{type(fallback).__name__}: {fallback}"
        if out_of_memory:
            log.warning(
                "the C3D readers ran out of memory",
                extra={"event": "c3d.rejected", "path": os.fspath(path), "fallback_error": detail},
            )
            raise ReaderOutOfMemory(
                "the C3D reader ran out of memory on this file, whose declared sizes "
                "are probably corrupt"
            ) from fallback
        if header.processor == "mips":
            raise UnsupportedC3D(
                "unsupported processor type: SGI/MIPS files could not be read "
                f"({file_terms(str(fallback))})"
            ) from fallback
        message = rejection(path, header, reason)
        # The readers' own words, for whoever debugs them; the client gets the file's terms.
        log.warning(
            "no reader could read the file",
            extra={
                "event": "c3d.rejected",
                "path": os.fspath(path),
                "ezc3d_error": reason,
                "fallback_error": detail,
                "shown": message,
            },
        )
        raise UnreadableC3D(message) from fallback
    return raw, [f"read with the fallback reader ({pyc3d_backend.READER}); ezc3d: {reason}", *notes]


RawReader = Callable[[str | os.PathLike[str], Header], tuple[RawC3D, list[str]]]


def _fallback_only(path: str | os.PathLike[str], header: Header) -> tuple[RawC3D, list[str]]:
    raw, notes = pyc3d_backend.read_raw(path, processor=header.processor, storage=header.storage)
    return raw, [f"read with the fallback reader ({pyc3d_backend.READER})", *notes]


def _load(path: str | os.PathLike[str], read: RawReader) -> Recording:
    header = read_header(path)
    file_size = os.path.getsize(path)
    # Check the header's own declaration before handing the bytes to a reader,
    # then again with what the parameters add.
    check_complete(header, file_size=file_size, point_frames=None)
    raw, warnings = read(path, header)
    check_complete(
        header,
        file_size=file_size,
        point_frames=_declared(raw, "POINT", "FRAMES"),
        point_used=_declared(raw, "POINT", "USED"),
        data_start=_declared(raw, "POINT", "DATA_START"),
        analog_per_frame=_analog_per_frame(raw),
    )
    return build_recording(raw, warnings=warnings)


def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Parse ``path`` and interpret it; raises a ``C3DError`` subclass on bad input."""
    return _load(path, _read_raw)


def load_recording_with_fallback_reader(path: str | os.PathLike[str]) -> Recording:
    """Like ``load_recording``, with the pure-Python reader only.

    For files on which ezc3d runs out of time: it spends over 30 s in system
    calls on some non-standard files (a 0.6 MB BKIN Dexterit-E export) that
    the fallback reads in 0.1 s.
    """
    return _load(path, _fallback_only)
