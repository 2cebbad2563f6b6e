"""What runs inside a multiprocessing pool's coverage worker besides ``compute_nu_bar``.

For the ``start_method`` values ``forkserver``, ``fork`` and ``spawn``
(``alice.service.coverage_mp``); the default worker (``process``) is
``alice.service.coverage_worker``. Kept apart from ``alice.service.coverage`` (the updater
and its settings, which import pydantic) so that the worker and its fork server import only
what ν̄ needs: this module (the standard library), ``alice.learning.rough_sets`` and numpy.
``WORKER_MODULES`` is the fork server's preload.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import threading

from alice.service.coverage_worker import WORKER_NAME
from alice.threads import name_os_thread

# Imported once by the fork server, so a worker (forked from it) starts without importing:
# the process-pool worker loop, the ν̄ code and the ``numpy.ma`` its ``np.unique`` imports
# on first use, this module, and ``alice.cli`` (a worker re-runs the daemon's main script,
# ``bin/alice`` or ``alice.__main__``, which imports it).
WORKER_MODULES = (
    "concurrent.futures.process",
    "numpy.ma",
    "alice.cli",
    "alice.learning.rough_sets",
    "alice.service.coverage_mp_worker",
)


def worker_init(nice: int = 0) -> None:
    """In the worker: name it ``alice-coverage`` (its command line is the fork server's),
    lower its priority by ``nice``, leave Ctrl-C to the daemon (a terminal sends SIGINT to
    the group), and exit when the daemon dies.

    A worker holds both ends of its own call queue, so a daemon killed with SIGKILL would
    leave it (and the fork server, which lives while any worker does) blocked for ever.
    """
    name_os_thread(WORKER_NAME)
    if nice:
        os.nice(nice)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = multiprocessing.parent_process()
    if parent is not None:
        watch = threading.Thread(target=_exit_with, args=(parent,), name="parent-watch")
        watch.daemon = True
        watch.start()


def _exit_with(parent: multiprocessing.process.BaseProcess) -> None:
    parent.join()  # returns when the parent's sentinel closes: the daemon is gone
    os._exit(0)
