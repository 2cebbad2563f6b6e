"""Kernel thread names: what /proc and bench_service.py read per thread."""

from __future__ import annotations

import os
import threading
from pathlib import Path

from alice.threads import name_os_thread, named_executor


def comm(tid: int) -> str:
    return Path(f"/proc/{os.getpid()}/task/{tid}/comm").read_text().strip()


def test_an_executor_thread_carries_its_name_for_the_kernel() -> None:
    pool = named_executor("sim-camera")
    try:
        tid = pool.submit(threading.get_native_id).result(timeout=10)
        assert comm(tid) == "sim-camera"
        assert (
            pool.submit(lambda: threading.current_thread().name).result().startswith("sim-camera")
        )
    finally:
        pool.shutdown()


def test_a_long_name_is_cut_to_the_kernels_fifteen_bytes() -> None:
    seen: list[str] = []

    def body() -> None:
        name_os_thread("a-very-long-thread-name")
        seen.append(comm(threading.get_native_id()))

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(10)
    assert seen == ["a-very-long-thr"]
