"""Silence the lines PyBullet's C code prints past Python's streams (used around its import and ``connect``)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def quiet_native_output() -> Iterator[None]:
    """Silence what native code writes to the process's stdout and stderr (file descriptors 1, 2).

    PyBullet prints ``pybullet build time: ...`` (stderr) when imported and ``argv[0]=`` (stdout)
    on every ``connect``, from C, past ``sys.stdout``: only a file-descriptor redirect catches
    them. Python's own streams and C's stdio buffers are flushed before and after, so nothing
    written outside the block is lost or reordered. The redirect is process-wide: output other
    threads write to fds 1/2 during the block (a few milliseconds) is dropped too. A stream
    that is not a real file descriptor (pytest's capture, a notebook) is left alone.
    """
    fds = []
    for stream, fd in ((sys.stdout, 1), (sys.stderr, 2)):
        try:
            if stream is not None:
                stream.flush()
            os.fstat(fd)
            fds.append(fd)
        except (OSError, ValueError, AttributeError):
            continue
    if not fds:
        yield
        return
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        _flush_c_stdio()
        for fd, copy in zip(fds, saved):
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def _flush_c_stdio() -> None:
    """``fflush(NULL)``: push C's buffered stdout (a pipe or file is block-buffered) to the redirected fd."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # no C library handle on this platform: nothing buffered to flush
        pass
