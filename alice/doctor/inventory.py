"""The board's cameras and serial adapters, read from sysfs and /dev (no device is opened).

Cameras are V4L2 capture nodes (``/sys/class/video4linux/videoN``); their formats come from
``v4l2-ctl --list-formats-ext`` when it is installed. Serial adapters are the USB tty nodes
(``ttyUSB*``, ``ttyACM*``) with the kernel driver bound to them and, for the usb-serial
drivers that have one (FTDI), the receive latency timer: 16 ms by default, which holds every
reply from the PIC for most of a 20 ms window (docs/OPERATIONS.md, "USB-serial adapters").
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

V4L2_CTL_TIMEOUT_S = 5.0
LOW_LATENCY_TIMER_MS = 1  # what deploy/99-alice.rules sets on FTDI adapters


@dataclass(frozen=True, slots=True)
class CameraInfo:
    """One V4L2 node: its path, the driver's name for it, stable links and formats."""

    device: Path
    name: str
    by_id: tuple[Path, ...] = ()
    formats: tuple[str, ...] = ()  # e.g. "MJPG 640x480 @ 30 fps"; empty if not known


@dataclass(frozen=True, slots=True)
class SerialAdapterInfo:
    """One USB tty: its path, kernel driver, receive latency timer (ms) if it has one."""

    device: Path
    driver: str
    latency_timer_ms: int | None = None
    by_id: tuple[Path, ...] = ()
    warnings: tuple[str, ...] = field(default=())


def _read(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8", errors="replace").strip()
    except OSError:
        return None


def _links_to(device: Path, folder: Path) -> tuple[Path, ...]:
    """The symlinks in ``folder`` (e.g. /dev/serial/by-id) that resolve to ``device``."""
    if not folder.is_dir():
        return ()
    found = []
    for link in sorted(folder.iterdir()):
        try:
            if link.is_symlink() and link.resolve().name == device.name:
                found.append(link)
        except OSError:
            continue
    return tuple(found)


def camera_formats(device: Path) -> tuple[str, ...]:
    """``v4l2-ctl``'s format list for ``device``, one "FOURCC WxH @ N fps" line per mode."""
    tool = shutil.which("v4l2-ctl")
    if tool is None:
        return ()
    try:
        done = subprocess.run(
            [tool, "-d", str(device), "--list-formats-ext"],
            capture_output=True,
            text=True,
            timeout=V4L2_CTL_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return ()
    return parse_v4l2_formats(done.stdout)


def parse_v4l2_formats(text: str) -> tuple[str, ...]:
    """Parse ``v4l2-ctl --list-formats-ext`` output into "FOURCC WxH @ N fps" lines."""
    modes: list[str] = []
    fourcc = size = ""
    for raw in text.splitlines():
        line = raw.strip()
        if line.startswith("[") and "'" in line:
            fourcc = line.split("'")[1]
        elif line.startswith("Size:"):
            size = line.split()[-1]
        elif line.startswith("Interval:") and "(" in line and fourcc and size:
            fps = line.rsplit("(", 1)[1].split()[0]
            modes.append(f"{fourcc} {size} @ {float(fps):g} fps")
    return tuple(modes)


def list_cameras(sys_root: Path = Path("/sys"), dev_root: Path = Path("/dev")) -> list[CameraInfo]:
    """Every V4L2 node the kernel lists, with its name, by-id links and formats."""
    folder = sys_root / "class" / "video4linux"
    if not folder.is_dir():
        return []
    cameras = []
    for node in sorted(folder.iterdir()):
        device = dev_root / node.name
        cameras.append(
            CameraInfo(
                device=device,
                name=_read(node / "name") or "?",
                by_id=_links_to(device, dev_root / "v4l" / "by-id"),
                formats=camera_formats(device) if device.exists() else (),
            )
        )
    return cameras


def _driver(tty: Path) -> str:
    driver = tty / "device" / "driver"
    try:
        return driver.resolve().name if driver.exists() else "?"
    except OSError:
        return "?"


def list_serial_adapters(
    sys_root: Path = Path("/sys"), dev_root: Path = Path("/dev")
) -> list[SerialAdapterInfo]:
    """Every USB serial tty (ttyUSB*, ttyACM*), its driver and latency timer."""
    folder = sys_root / "class" / "tty"
    if not folder.is_dir():
        return []
    adapters = []
    for tty in sorted(folder.iterdir()):
        if not tty.name.startswith(("ttyUSB", "ttyACM")):
            continue
        device = dev_root / tty.name
        timer_text = _read(sys_root / "bus" / "usb-serial" / "devices" / tty.name / "latency_timer")
        timer = int(timer_text) if timer_text and timer_text.isdigit() else None
        warnings: tuple[str, ...] = ()
        if timer is not None and timer > LOW_LATENCY_TIMER_MS:
            warnings = (
                f"latency timer {timer} ms holds the PIC's replies; install "
                f"deploy/99-alice.rules (sets it to {LOW_LATENCY_TIMER_MS} ms) or run "
                f"'setserial {device} low_latency'",
            )
        adapters.append(
            SerialAdapterInfo(
                device=device,
                driver=_driver(tty),
                latency_timer_ms=timer,
                by_id=_links_to(device, dev_root / "serial" / "by-id"),
                warnings=warnings,
            )
        )
    return adapters
