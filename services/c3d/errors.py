"""Why a C3D file could not be read, as types the API and CLI map to messages.

Every error carries a stable ``code`` (for machines) and a message written for a
person who uploaded the file and has to decide what to do about it.
"""

from __future__ import annotations


class C3DError(Exception):
    """A C3D file could not be turned into a recording."""

    code = "c3d_error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __reduce__(self) -> tuple[type[C3DError], tuple[str]]:
        # Errors cross the sandbox's process boundary by pickling; keep them
        # constructible from the message alone.
        return (type(self), (self.message,))


class NotC3D(C3DError):
    """The bytes do not start like a C3D file."""

    code = "not_c3d"


class TruncatedC3D(C3DError):
    """The data section is shorter than the header and parameters declare."""

    code = "truncated"


class UnsupportedC3D(C3DError):
    """A valid-looking file using a variant no reader here supports."""

    code = "unsupported"


class UnreadableC3D(C3DError):
    """The reader rejected the file (corrupt parameters, inconsistent sizes...)."""

    code = "unreadable"


class UnknownUnits(C3DError):
    """POINT:UNITS names a unit that cannot be converted to millimetres safely."""

    code = "unknown_units"


class ReaderCrashed(C3DError):
    """The native C3D reader died (for example with a segmentation fault)."""

    code = "reader_crashed"


class ReaderTimeout(C3DError):
    """The reader did not finish within the wall-clock limit."""

    code = "reader_timeout"


class ReaderOutOfMemory(C3DError):
    """Reading the file needed more memory than the sandbox allows."""

    code = "reader_out_of_memory"
