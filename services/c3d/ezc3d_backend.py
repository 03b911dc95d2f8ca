"""Read a C3D file with ezc3d (the primary, native reader) into a ``RawC3D``."""

from __future__ import annotations

import os

import ezc3d
import numpy as np

from services.c3d.raw import ParamValue, RawC3D

READER = "ezc3d"
READER_VERSION = str(ezc3d.__version__)

# ezc3d refuses some files that are merely non-standard ("The format is not
# standard. If you want to ignore this error, set ignoreBadFormatting..."),
# e.g. BKIN Dexterit-E exports. We retry those leniently and say so.
_BAD_FORMATTING = "format is not standard"


def read_raw(
    path: str | os.PathLike[str], *, processor: str, storage: str
) -> tuple[RawC3D, list[str]]:
    """Parse ``path`` with ezc3d. Returns the raw data and reader warnings.

    ``processor`` and ``storage`` come from our own header parse: ezc3d does not
    expose them. Exceptions from ezc3d propagate unchanged for the caller to
    classify.
    """
    warnings: list[str] = []
    try:
        c = ezc3d.c3d(os.fspath(path), extract_forceplat_data=False)
    except OSError as exc:
        if _BAD_FORMATTING not in str(exc):
            raise
        c = ezc3d.c3d(os.fspath(path), extract_forceplat_data=False, ignore_bad_formatting=True)
        warnings.append("the file does not follow the C3D standard strictly; read leniently")

    header = c["header"]
    # ezc3d gives (4, points, frames) with the homogeneous 1 in row 3 and NaN
    # already where the residual is negative.
    stored = np.asarray(c["data"]["points"], dtype=np.float64)
    points = np.ascontiguousarray(np.transpose(stored[:3], (2, 1, 0)))

    params: dict[str, dict[str, ParamValue]] = {}
    for group_name, group in c["parameters"].items():
        if not isinstance(group, dict):
            continue
        converted: dict[str, ParamValue] = {}
        for name, param in group.items():
            if name == "__METADATA__" or not isinstance(param, dict):
                continue
            value = param.get("value")
            if isinstance(value, np.ndarray):
                # File order: the first dimension varies fastest (EVENT:TIMES
                # comes back as (2, n): minutes row, seconds row).
                converted[name] = value.ravel(order="F")
            elif isinstance(value, list):
                converted[name] = [str(v) for v in value]
        params[group_name] = converted

    analog_used = params.get("ANALOG", {}).get("USED")
    analog_channels = (
        int(analog_used[0])
        if isinstance(analog_used, np.ndarray) and analog_used.size
        else int(header["analogs"]["size"])
    )
    raw = RawC3D(
        points=points,
        rate_hz=float(header["points"]["frame_rate"]),
        # ezc3d reports the first frame 0-based; the header stores it 1-based.
        first_frame=int(header["points"]["first_frame"]) + 1,
        processor=processor,
        storage=storage,
        analog_channels=analog_channels,
        analog_rate_hz=float(header["analogs"]["frame_rate"]) if analog_channels else 0.0,
        reader=READER,
        reader_version=READER_VERSION,
        params=params,
    )
    return raw, warnings
