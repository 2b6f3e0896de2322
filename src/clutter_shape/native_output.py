"""Keep chatter of native libraries (PyBullet's banner, V-HACD's progress) off the terminal."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

try:
    _LIBC = ctypes.CDLL(None)
except OSError:  # pragma: no cover - platforms without a loadable C library
    _LIBC = None


@contextlib.contextmanager
def silence_native_output() -> Iterator[None]:
    """Point file descriptors 1 and 2 at /dev/null while the block runs.

    C code writes to the descriptors directly, so ``contextlib.redirect_stdout`` cannot
    catch it. Python's and the C library's buffers are flushed on both sides of the
    block, so nothing of ours is lost and nothing of theirs leaks out later.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        saved = [os.dup(1), os.dup(2)]
    except OSError:  # no usable descriptors: nothing to protect
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        if _LIBC is not None:
            _LIBC.fflush(None)
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in [*saved, devnull]:
            os.close(fd)
