"""The project's one pybullet import, with pybullet's C-level chatter kept out of our output.

pybullet prints its build banner to fd 2 on import and URDF parsing chatter to fd 1 on loads,
below Python's ``sys.stdout``; `quiet_stdout` points those file descriptors at /dev/null for a
block. Import ``pb`` from here, never ``pybullet`` directly, so the banner is silenced once.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator


def _flush_c_stdio() -> None:
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


@contextlib.contextmanager
def quiet_stdout(include_stderr: bool = False) -> Iterator[None]:
    """Silence C-level writes to stdout (fd 1), and optionally stderr (fd 2), in the block.

    pybullet prints URDF parsing chatter straight to fd 1 (and its build banner to fd 2),
    which would corrupt a service's log or a CLI's output. Process-wide while active: keep the
    blocks short.
    """
    fds = [1, 2] if include_stderr else [1]
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        _flush_c_stdio()  # C-buffered output must drain into /dev/null, not after restore
        for fd, keep in zip(fds, saved, strict=True):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(devnull)


with quiet_stdout(include_stderr=True):
    import pybullet as pb

__all__ = ["pb", "quiet_stdout"]
