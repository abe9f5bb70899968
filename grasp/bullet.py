"""pybullet without its chatter: the C library prints its build time on import (to stderr) and
``argv[0]=`` on every connection (to stdout), where it would interleave with the command line's output."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def c_output_silenced():
    """Send what C code prints to file descriptors 1 and 2 to /dev/null for the duration."""
    sys.stdout.flush()
    sys.stderr.flush()
    _LIBC.fflush(None)
    saved = [os.dup(1), os.dup(2)]
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), 1)
        os.dup2(null.fileno(), 2)
    try:
        yield
    finally:
        _LIBC.fflush(None)
        for fd, copy in zip((1, 2), saved):
            os.dup2(copy, fd)
            os.close(copy)


with c_output_silenced():
    import pybullet
    from pybullet_utils import bullet_client


def connect() -> bullet_client.BulletClient:
    """A new DIRECT (no GUI) physics client."""
    with c_output_silenced():
        return bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
