"""Child processes that end with the process that started them.

A compare's pool workers and the ``lerobot-train`` runs they start would otherwise outlive a
compare that is killed (SIGTERM, SIGKILL, a closed SSH session), go on burning the cores for the
rest of their jobs, and write into the folder a resumed compare is writing into.
"""

from __future__ import annotations

import ctypes
import os
import select
import signal
import sys
import threading

_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """Ask the kernel to send this process SIGTERM when its parent ends (Linux; elsewhere nothing).
    Use as a pool initializer or a subprocess's ``preexec_fn``."""
    if sys.platform.startswith("linux"):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def die_with(pid: int) -> None:
    """Send this process SIGTERM when process ``pid`` ends, whoever its parent is (a forkserver's
    children: their parent outlives the process that asked for them). A daemon thread waits on the
    process's pidfd (Linux ≥ 5.3; elsewhere, or if ``pid`` is gone already, :func:`die_with_parent`'s
    rule alone). Use as a pool initializer (``initargs=(os.getpid(),)``)."""
    die_with_parent()
    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        return

    def wait() -> None:
        select.select([fd], [], [])  # readable once the process has ended
        os.kill(os.getpid(), signal.SIGTERM)

    threading.Thread(target=wait, name=f"die-with-{pid}", daemon=True).start()
