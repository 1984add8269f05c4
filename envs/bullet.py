"""pybullet, imported once and quietly, for every env built on it (Push & Switch, Stacking)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
from collections.abc import Iterator

_LIBC = ctypes.CDLL(None)


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence the C-level prints pybullet makes on import and connect ("pybullet build time", "argv[0]=")."""
    try:
        fds = [sys.stdout.fileno(), sys.stderr.fileno()]
    except (AttributeError, OSError, ValueError):  # a captured or replaced stream: nothing to silence
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(fd) for fd in fds]
    try:
        with open(os.devnull, "w") as devnull:
            for fd in fds:
                os.dup2(devnull.fileno(), fd)
            yield
    finally:
        _LIBC.fflush(None)  # C stdio buffers what pybullet printed; drop it while the streams are /dev/null
        for fd, keep in zip(fds, saved):
            os.dup2(keep, fd)
            os.close(keep)


with quiet_stdout():
    import pybullet as p
    from pybullet_utils.bullet_client import BulletClient

__all__ = ["BulletClient", "p", "quiet_stdout"]
