"""Fallback reader: the pure-Python ``c3d`` package, for files ezc3d refuses.

ezc3d 1.7 does not read SGI/MIPS (big-endian) files at all, and rejects a few
non-standard but readable ones (PhoeniX's float OFFSET parameter, a duplicated
parameter name). The ``c3d`` package reads those.
"""

from __future__ import annotations

import os
import warnings
from importlib.metadata import version

import c3d
import numpy as np

from services.c3d.raw import ParamValue, RawC3D

READER = "c3d"
READER_VERSION = version("c3d")


def _param_value(param: c3d.Param) -> ParamValue | None:
    size = param.bytes_per_element
    if size == -1:
        if not param.dimensions or len(param.dimensions) == 1:
            return [param.string_value]
        return [str(s) for s in param.string_array]
    scalar = not param.dimensions
    if size == 4:
        return np.atleast_1d(np.asarray(param.float_value if scalar else param.float_array))
    if size == 2:
        return np.atleast_1d(np.asarray(param.int16_value if scalar else param.int16_array))
    if size == 1:
        return np.atleast_1d(np.asarray(param.int8_value if scalar else param.int8_array))
    return None


def read_raw(
    path: str | os.PathLike[str], *, processor: str, storage: str
) -> tuple[RawC3D, list[str]]:
    """Parse ``path`` with the ``c3d`` package. Returns the raw data and its warnings.

    The package reports what it works around (a missing parameter, an early
    end of file) through ``warnings.warn``; those become recording warnings.
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        raw = _read(path, processor=processor, storage=storage)
    notes = [" ".join(str(w.message).split()) for w in caught]
    return raw, list(dict.fromkeys(notes))


def _read(path: str | os.PathLike[str], *, processor: str, storage: str) -> RawC3D:
    with open(path, "rb") as handle:
        reader = c3d.Reader(handle)
        params: dict[str, dict[str, ParamValue]] = {}
        for group_name, group in reader.group_items():
            converted: dict[str, ParamValue] = {}
            for name, param in group.param_items():
                value = _param_value(param)
                if value is not None:
                    # c3d shapes arrays with the first file dimension last; a C-order
                    # ravel is the file order, matching the ezc3d backend.
                    converted[name] = value.ravel() if isinstance(value, np.ndarray) else value
            params[str(group_name)] = converted

        n_points = int(reader.point_used)
        frames: list[np.ndarray] = []
        for _, pts, _ in reader.read_frames(copy=True, analog_transform=False, check_nan=True):
            xyz = np.asarray(pts[:, :3], dtype=np.float64)
            xyz[pts[:, 3] < 0] = np.nan
            frames.append(xyz)
        points = np.stack(frames) if frames else np.empty((0, n_points, 3))

        analog_channels = int(reader.analog_used)
        return RawC3D(
            points=points,
            rate_hz=float(reader.point_rate),
            first_frame=int(reader.first_frame),
            processor=processor,
            storage=storage,
            analog_channels=analog_channels,
            analog_rate_hz=float(reader.analog_rate) if analog_channels else 0.0,
            reader=READER,
            reader_version=READER_VERSION,
            params=params,
        )
