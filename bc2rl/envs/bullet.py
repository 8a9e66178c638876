"""PyBullet import and connection without the C library's banners on stdout."""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import sys

_libc = ctypes.CDLL(None)


@contextlib.contextmanager
def _quiet():
    """Silence the process's stdout and stderr descriptors (C-level prints) within the block.

    Works on descriptors 1 and 2 themselves, so it holds while rich or pytest stand in for
    ``sys.stdout``; Python exceptions still propagate and print after the block.
    """
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(AttributeError, ValueError, OSError):
            stream.flush()
    saved = []
    try:
        with open(os.devnull, "w") as devnull:
            for fd in (1, 2):
                with contextlib.suppress(OSError):
                    saved.append((fd, os.dup(fd)))
                    os.dup2(devnull.fileno(), fd)
            yield
            _libc.fflush(None)  # C stdio buffers its output: flush it into /dev/null
    finally:
        for fd, copy in saved:
            os.dup2(copy, fd)
            os.close(copy)


with _quiet():
    import pybullet as p  # noqa: E402  (prints its build time to stderr on import)
    import pybullet_data  # noqa: E402


class Client:
    """One PyBullet physics server: ``client.f(...)`` calls ``pybullet.f(..., physicsClientId=id)``.

    Like pybullet_utils' BulletClient, but each function is bound once and cached, instead of a
    new partial on every call (which cost ~20 % of an env step).
    """

    def __init__(self, gui: bool = False) -> None:
        with _quiet():
            self._id = p.connect(p.GUI if gui else p.DIRECT)

    def __getattr__(self, name: str):
        attr = getattr(p, name)
        if callable(attr):
            attr = functools.partial(attr, physicsClientId=self._id)
            setattr(self, name, attr)  # cached: later lookups never reach __getattr__
        return attr

    def disconnect(self) -> None:
        if self._id >= 0:
            p.disconnect(physicsClientId=self._id)
            self._id = -1


def connect(gui: bool = False) -> Client:
    """A new PyBullet client (DIRECT, or GUI when ``gui``), without the connection banner."""
    return Client(gui)


__all__ = ["p", "pybullet_data", "Client", "connect"]
