"""Child processes that end with the process that started them.

A compare's pool workers and the ``lerobot-train`` runs they start would otherwise outlive a
compare that is killed (SIGTERM, SIGKILL, a closed SSH session), go on burning the cores for the
rest of their jobs, and write into the folder a resumed compare is writing into.
"""

from __future__ import annotations

import ctypes
import signal
import sys

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent ends (Linux; elsewhere nothing).
    Use as a pool initializer or a subprocess's ``preexec_fn``."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
