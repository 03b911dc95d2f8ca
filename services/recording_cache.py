"""Parsed arrays a worker read recently, kept in memory: most runs reuse a recording.

An arrays key names its content (the original's sha256 and the reader that
parsed it; a reparse writes a new key), so an entry can never be stale. The
arrays are made read-only: a comparison that tried to change them in place
would fail loudly rather than corrupt the next run's input.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import Final

from services.c3d.arrays import recording_from_npz
from services.c3d.recording import Recording
from services.storage.blobs import BlobStore

# Per process: a worker child holds this much at most (a 600 x 50 recording
# is 0.7 MB; a long full-body one tens of MB).
DEFAULT_BUDGET_BYTES: Final = 256 * 1024 * 1024


class RecordingCache:
    """Recordings by arrays key, least recently used out first once over ``budget_bytes``."""

    def __init__(self, budget_bytes: int = DEFAULT_BUDGET_BYTES) -> None:
        self.budget_bytes = budget_bytes
        self._entries: OrderedDict[str, Recording] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def load(self, blobs: BlobStore, key: str) -> Recording:
        with self._lock:
            found = self._entries.get(key)
            if found is not None:
                self._entries.move_to_end(key)
                return found
        recording = recording_from_npz(blobs.read_bytes(key))
        recording.positions_mm.flags.writeable = False
        size = recording.positions_mm.nbytes
        if size > self.budget_bytes:
            return recording
        with self._lock:
            if key not in self._entries:
                self._entries[key] = recording
                self._bytes += size
            while self._bytes > self.budget_bytes:
                _, old = self._entries.popitem(last=False)
                self._bytes -= old.positions_mm.nbytes
        return recording
