"""Reading the files named on the command line, with failures as ``BadInput``."""

from __future__ import annotations

from pathlib import Path

from cli.common import BadInput
from services.c3d.errors import C3DError
from services.c3d.recording import Recording
from services.c3d.sandbox import read_c3d


def read_recording(path: Path) -> Recording:
    # Checked here so a typo gets a plain message instead of whatever the
    # reader's sandbox makes of a missing path.
    if not path.exists():
        raise BadInput(f"{path}: no such file")
    if not path.is_file():
        raise BadInput(f"{path}: not a file")
    try:
        return read_c3d(path)
    except C3DError as exc:
        raise BadInput(f"{path}: {exc.message}") from exc
    except OSError as exc:
        raise BadInput(f"{path}: {exc.strerror or exc}") from exc
