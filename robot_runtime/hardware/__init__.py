"""Hardware: the interfaces every backend implements, and the built-in backends.

``BUILTIN_BACKENDS`` (the same dict as :data:`robot_runtime.hardware.backends.BUILTIN`) is imported lazily, so
importing the interfaces does not pull in OpenCV, PyAV or the backends.
"""

from typing import Any


def __getattr__(name: str) -> Any:
    if name == "BUILTIN_BACKENDS":
        from .backends import BUILTIN

        return BUILTIN
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
