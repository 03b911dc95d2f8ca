"""Where a parameter's value sits in a real C3D file, for tests that corrupt one value.

Written from the C3D format description (parameter section at the header's
block, 4-byte preamble, then entries of: name length, group id, name, offset
to the next entry, and for a parameter its type, dimensions and data), so
that tests do not rely on the code they test. Intel files only.
"""

from __future__ import annotations

import struct


def value_offset(data: bytes, group: str, name: str) -> int:
    """The byte offset of the first element of ``group:name``'s value."""
    pos = (data[0] - 1) * 512 + 4
    groups: dict[int, str] = {}
    params: dict[tuple[int, str], int] = {}
    while True:
        nchars, gid = struct.unpack_from("bb", data, pos)
        if nchars == 0:
            break
        entry = data[pos + 2 : pos + 2 + abs(nchars)].decode("latin-1").upper()
        here = pos + 2 + abs(nchars)
        (offset,) = struct.unpack_from("<h", data, here)
        if gid < 0:
            groups[-gid] = entry
        else:
            params[(gid, entry)] = here + 4 + data[here + 3]
        if offset == 0:
            break
        pos = here + offset
    ids = {v: k for k, v in groups.items()}
    return params[(ids[group.upper()], name.upper())]


def with_float(data: bytes, group: str, name: str, value: float) -> bytes:
    """``data`` with the first element of the float parameter ``group:name`` set to ``value``."""
    offset = value_offset(data, group, name)
    return data[:offset] + struct.pack("<f", value) + data[offset + 4 :]
