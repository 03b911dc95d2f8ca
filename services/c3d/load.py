"""Read one C3D file into a ``Recording``, in this process.

This is what runs inside the sandbox (``sandbox.py``); call ``read_c3d`` from
there rather than this directly on untrusted files, since ezc3d can crash or
hang the calling process on corrupted input.
"""

from __future__ import annotations

import logging
import os

from services.c3d import ezc3d_backend, pyc3d_backend
from services.c3d.build import build_recording
from services.c3d.errors import C3DError, UnreadableC3D, UnsupportedC3D
from services.c3d.header import Header, check_complete, read_header
from services.c3d.raw import RawC3D
from services.c3d.recording import Recording

log = logging.getLogger(__name__)


def _declared(raw: RawC3D, group: str, name: str) -> int | None:
    value = raw.first_number(group, name)
    return None if value is None else int(value)


def _read_raw(path: str | os.PathLike[str], header: Header) -> tuple[RawC3D, list[str]]:
    try:
        return ezc3d_backend.read_raw(path, processor=header.processor, storage=header.storage)
    except C3DError:
        raise
    except Exception as primary:
        # ezc3d refuses some valid files (SGI/MIPS byte order, a float OFFSET,
        # a duplicated parameter); the pure-Python reader handles those.
        reason = str(primary).split("\n")[0].strip() or type(primary).__name__
        log.info(
            "ezc3d refused the file; trying the fallback reader",
            extra={"event": "c3d.fallback", "path": os.fspath(path), "ezc3d_error": reason},
        )
        try:
            raw = pyc3d_backend.read_raw(path, processor=header.processor, storage=header.storage)
        except Exception as fallback:
            if header.processor == "mips":
                raise UnsupportedC3D(
                    "unsupported processor type: SGI/MIPS files could not be read "
                    f"({type(fallback).__name__}: {fallback})"
                ) from fallback
            raise UnreadableC3D(f"the C3D reader rejected this file: {reason}") from primary
        return raw, [f"read with the fallback reader ({pyc3d_backend.READER}); ezc3d: {reason}"]


def load_recording(path: str | os.PathLike[str]) -> Recording:
    """Parse ``path`` and interpret it; raises a ``C3DError`` subclass on bad input."""
    header = read_header(path)
    file_size = os.path.getsize(path)
    # Check the header's own declaration before handing the bytes to a reader.
    check_complete(header, file_size=file_size, point_frames=None)
    raw, warnings = _read_raw(path, header)
    check_complete(
        header,
        file_size=file_size,
        point_frames=_declared(raw, "POINT", "FRAMES"),
        point_used=_declared(raw, "POINT", "USED"),
        data_start=_declared(raw, "POINT", "DATA_START"),
    )
    return build_recording(raw, warnings=warnings)
