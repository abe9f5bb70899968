"""pybullet without its chatter: the C library prints its build time on import and ``argv[0]=`` on every
connection to standard output, where it would interleave with the command line's own output."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def c_stdout_silenced():
    """Send what C code prints to file descriptor 1 to /dev/null for the duration (buffers flushed)."""
    sys.stdout.flush()
    _LIBC.fflush(None)
    saved = os.dup(1)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
    try:
        yield
    finally:
        _LIBC.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)


with c_stdout_silenced():
    import pybullet
    from pybullet_utils import bullet_client


def connect() -> bullet_client.BulletClient:
    """A new DIRECT (no GUI) physics client."""
    with c_stdout_silenced():
        return bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
