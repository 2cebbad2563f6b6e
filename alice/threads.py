"""Threads the operating system can tell apart.

Python's thread names stay inside Python; ``top -H``, ``/proc/<pid>/task/*/comm`` and
``benchmarks/bench_service.py`` see every thread as ``python``. :func:`name_os_thread` sets
the kernel's name (15 bytes, Linux ``prctl(PR_SET_NAME)``) of the calling thread, and
:func:`named_executor` makes a one-thread executor whose thread carries its name, so the
CPU of each stage can be read per thread.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
from concurrent.futures import ThreadPoolExecutor

_PR_SET_NAME = 15
_libc = (
    ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True) if sys.platform == "linux" else None
)


def name_os_thread(name: str) -> None:
    """Name the calling thread for the kernel; a no-op where that is not possible."""
    if _libc is None:
        return
    _libc.prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)


def named_executor(name: str) -> ThreadPoolExecutor:
    """A one-thread executor whose thread is named ``name`` for Python and the kernel."""
    return ThreadPoolExecutor(
        1, thread_name_prefix=name, initializer=name_os_thread, initargs=(name,)
    )
