"""The built-in backends, by name. The runtime's core plugin registers them through ``robot_runtime_backends``,
exactly as a plugin registers its own (the iCub backend, for one)."""

from __future__ import annotations

from .demo import DemoBackend
from .file_source import FileBackend
from .interfaces import Backend
from .recording import ReplayBackend
from .webcam import WebcamBackend

BUILTIN: dict[str, type[Backend]] = {
    b.name: b for b in (DemoBackend, FileBackend, WebcamBackend, ReplayBackend)
}
