"""Fault row: the disk is full, or read-only, when the tables are saved.

The store directory is a real, tiny filesystem: a 1 MiB tmpfs mounted for the test (the
tests run as root, as CI does). "Full": a filler file takes every free block, so the next
save fails with ENOSPC. "Read-only": the mount is remounted read-only (EROFS). Expected:
the failure is reported on ``/health`` (component ``store``), counted on ``/metrics`` and
logged; the file saved before stays byte for byte as it was and loads; control goes on;
once the space is freed (remounted read-write) saves succeed again and health recovers.
"""

from __future__ import annotations

import errno
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from alice.service.store import LoadStatus, NpzTableStore
from tests.faults.conftest import AliceService, ServiceFactory, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

CONTROLLER = "rf_q_learning"
EPISODES = {"learning": {"t_min": 10, "t_max": 30}, "loop": {"controller": CONTROLLER}}


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs at ``tmp_path / "state"`` (the store directory of ``alice_service``)."""
    mount_point = tmp_path / "state"
    mount_point.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m,mode=0755", "tmpfs", str(mount_point)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert done.returncode == 0, (
        f"these tests mount a tmpfs and need root (CAP_SYS_ADMIN): {done.stderr.strip()}"
    )
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def fill(directory: Path) -> Path:
    """Write a filler file until the filesystem says ENOSPC."""
    filler = directory / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError as exc:
        assert exc.errno == errno.ENOSPC, exc
    finally:
        os.close(fd)
    return filler


def saves_failed(service: AliceService) -> float:
    return service.metrics()["alice_store_save_failures_total"]


def store_health(service: AliceService) -> dict[str, Any]:
    return dict(service.health()["components"]["store"])


def good_saved_file(service: AliceService, path: Path) -> bytes:
    """Wait for a save to land, then return the file's bytes."""
    wait_until(lambda: path.exists() and store_health(service)["ok"], 30, "a first save")
    return path.read_bytes()


def check_failing_saves(service: AliceService, path: Path, saved: bytes, reason: str) -> None:
    """Saves fail with ``reason`` on health, metrics and log; the old file stays; control
    goes on."""
    failed_before = saves_failed(service)
    wait_until(lambda: saves_failed(service) >= failed_before + 3, 30, "failing saves")
    health = store_health(service)
    assert not health["ok"] and reason in health["detail"], health
    assert reason in service.logs(10**9) and "cannot save" in service.logs(10**9)
    episodes = service.status()["episode"]
    wait_until(lambda: service.status()["episode"] > episodes + 2, 30, "episodes going on")
    assert service.health()["components"]["link"]["ok"]
    assert path.read_bytes() == saved, "the previous tables were changed"
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]


def check_recovers(service: AliceService, path: Path, saved: bytes) -> None:
    wait_until(lambda: store_health(service)["ok"], 30, "a save to succeed again")
    assert path.read_bytes() != saved
    steps = service.status()["steps_total"]
    assert service.stop() == 0, service.logs()
    result = NpzTableStore(path.parent).load(CONTROLLER)
    assert result.status is LoadStatus.LOADED, result.reason
    assert result.tables is not None and result.tables.steps >= steps


def test_disk_full_when_saving(alice_service: ServiceFactory, small_disk: Path) -> None:
    service = alice_service(EPISODES)
    path = small_disk / f"{CONTROLLER}.npz"
    saved = good_saved_file(service, path)
    filler = fill(small_disk)
    saved = path.read_bytes()  # a save may have landed while filling
    check_failing_saves(service, path, saved, os.strerror(errno.ENOSPC))
    filler.unlink()
    check_recovers(service, path, saved)


def test_disk_read_only_when_saving(alice_service: ServiceFactory, small_disk: Path) -> None:
    service = alice_service(EPISODES)
    path = small_disk / f"{CONTROLLER}.npz"
    good_saved_file(service, path)
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    saved = path.read_bytes()
    check_failing_saves(service, path, saved, os.strerror(errno.EROFS))
    subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=True)
    check_recovers(service, path, saved)
