"""Compiles ``vit_frame.c`` once per machine and model shape, and loads it with ctypes.

Why at run time rather than at install: the kernel's loop sizes are the model's dimensions (fixed at compile time,
so every loop unrolls into registers), and a checkpoint may bring other dimensions. A build takes ~1 s with the C
compiler every Linux machine with a Python toolchain has (``cc``, or ``$CC``); the library is cached under
``$ROBOT_RUNTIME_CACHE`` (default ``~/.cache/robot-runtime``), keyed by the source, the flags and the dimensions,
and written atomically, so processes starting together do not trip over each other. Where there is no compiler
or no AVX2 + FMA (e.g. ARM), :func:`load` raises :class:`NativeUnavailable` with the reason, and the caller uses
the torch modules instead (the same numbers, ~3x slower per frame: 9 ms against 2.7 in bench_xae).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

SOURCE = Path(__file__).with_name("vit_frame.c")
FLAGS = ("-O3", "-std=c11", "-shared", "-fPIC", "-fno-math-errno", "-Werror=implicit-function-declaration")


class NativeUnavailable(RuntimeError):
    """The compiled ViT kernel cannot be used here; the message says why."""


class VitLibrary:
    """The compiled kernel for one model shape: sizes of its buffers and the per-frame entry point."""

    def __init__(self, lib: ctypes.CDLL) -> None:
        self._lib = lib
        self.param_floats = int(lib.vit_param_floats())
        self.scratch_floats = int(lib.vit_scratch_floats())
        frame = lib.vit_frame
        frame.argtypes = [ctypes.c_void_p] * 5
        frame.restype = ctypes.c_int
        self.frame = frame  # (params, scratch, crop, emb, att) addresses -> 0


def cache_dir() -> Path:
    env = os.environ.get("ROBOT_RUNTIME_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "robot-runtime"


@functools.lru_cache(maxsize=None)
def load(dim: int, heads: int, hidden: int, out: int, depth: int) -> VitLibrary:
    """The kernel for a ViT of these sizes, compiled on first use; :class:`NativeUnavailable` where it cannot be."""
    if dim % heads or dim % 6 or hidden % 6:
        raise NativeUnavailable(f"the kernel takes an embedding divisible by its {heads} heads and, like the MLP "
                                f"width, by 6 (this one: {dim}, {hidden})")
    defines = tuple(f"-DVIT_{k}={v}" for k, v in (("D", dim), ("H", heads), ("F", hidden), ("OUT", out),
                                                   ("DEPTH", depth)))
    cc = os.environ.get("CC", "cc")
    source = SOURCE.read_bytes()
    key = hashlib.sha256(source + repr((cc, FLAGS, defines)).encode()).hexdigest()[:16]
    path = cache_dir() / f"vit_frame-{key}.so"
    if not path.exists():
        _compile(cc, defines, path)
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as e:
        raise NativeUnavailable(f"cannot load {path}: {e}") from None
    if not lib.vit_cpu_ok():
        raise NativeUnavailable("this CPU lacks AVX2 + FMA")
    return VitLibrary(lib)


def _compile(cc: str, defines: tuple[str, ...], path: Path) -> None:
    if shutil.which(cc) is None:
        raise NativeUnavailable(f"no C compiler ({cc!r} not found; install gcc, or set CC)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".so.tmp")
        os.close(fd)
    except OSError as e:
        raise NativeUnavailable(f"cache directory {path.parent} not writable ({e.strerror}); set ROBOT_RUNTIME_CACHE")
    try:
        r = subprocess.run([cc, *FLAGS, *defines, "-o", tmp, str(SOURCE), "-lm"], capture_output=True, text=True)
        if r.returncode != 0:
            lines = r.stderr.strip().splitlines() or ["no output"]
            first = next((line for line in lines if "error" in line), lines[0])
            raise NativeUnavailable(f"{cc} failed on {SOURCE.name}: {first}")
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
