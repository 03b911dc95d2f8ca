"""Reading C3D files into ``Recording`` objects, safely.

``read_c3d`` parses in a sandboxed child process; ``load_recording`` (in
``load.py``) is the unsandboxed parse it runs there.
"""

from services.c3d.errors import C3DError
from services.c3d.recording import Event, FileInfo, Recording, SetAsidePoint
from services.c3d.sandbox import ReaderSandbox, default_sandbox, read_c3d

__all__ = [
    "C3DError",
    "Event",
    "FileInfo",
    "ReaderSandbox",
    "Recording",
    "SetAsidePoint",
    "default_sandbox",
    "read_c3d",
]
