"""The board inventory read from a sysfs tree (a built one: this machine has no USB adapters)."""

from __future__ import annotations

import os
from pathlib import Path

from alice.doctor.inventory import list_cameras, list_serial_adapters, parse_v4l2_formats

# What `v4l2-ctl --list-formats-ext` prints for a typical UVC webcam (format of v4l-utils 1.2x).
V4L2_CTL = """ioctl: VIDIOC_ENUM_FMT
\tType: Video Capture

\t[0]: 'MJPG' (Motion-JPEG, compressed)
\t\tSize: Discrete 640x480
\t\t\tInterval: Discrete 0.033s (30.000 fps)
\t\t\tInterval: Discrete 0.067s (15.000 fps)
\t\tSize: Discrete 320x240
\t\t\tInterval: Discrete 0.033s (30.000 fps)
\t[1]: 'YUYV' (YUYV 4:2:2)
\t\tSize: Discrete 640x480
\t\t\tInterval: Discrete 0.050s (20.000 fps)
"""


def test_v4l2_formats_are_one_line_per_mode() -> None:
    assert parse_v4l2_formats(V4L2_CTL) == (
        "MJPG 640x480 @ 30 fps",
        "MJPG 640x480 @ 15 fps",
        "MJPG 320x240 @ 30 fps",
        "YUYV 640x480 @ 20 fps",
    )
    assert parse_v4l2_formats("") == ()


def build_board(root: Path) -> tuple[Path, Path]:
    """A sysfs + /dev with an FTDI adapter at 16 ms, a CDC-ACM PIC and one camera."""
    sys_root, dev = root / "sys", root / "dev"
    for name, driver in (("ttyUSB0", "ftdi_sio"), ("ttyACM0", "cdc_acm")):
        (sys_root / "drivers" / driver).mkdir(parents=True, exist_ok=True)
        device = sys_root / "devices" / name
        device.mkdir(parents=True)
        os.symlink(sys_root / "drivers" / driver, device / "driver")
        tty = sys_root / "class" / "tty" / name
        tty.mkdir(parents=True)
        os.symlink(device, tty / "device")
        (dev / name).parent.mkdir(parents=True, exist_ok=True)
        (dev / name).touch()
    (sys_root / "class" / "tty" / "ttyS0").mkdir()  # a built-in UART: not a USB adapter
    usb0 = sys_root / "bus" / "usb-serial" / "devices" / "ttyUSB0"
    usb0.mkdir(parents=True)
    (usb0 / "latency_timer").write_text("16\n")
    by_id = dev / "serial" / "by-id"
    by_id.mkdir(parents=True)
    os.symlink(dev / "ttyUSB0", by_id / "usb-FTDI_FT232R_A1B2C3-if00-port0")
    video = sys_root / "class" / "video4linux" / "video0"
    video.mkdir(parents=True)
    (video / "name").write_text("USB2.0 HD UVC WebCam\n")
    return sys_root, dev


def test_serial_adapters_with_driver_latency_timer_and_a_warning(tmp_path: Path) -> None:
    sys_root, dev = build_board(tmp_path)
    adapters = {a.device.name: a for a in list_serial_adapters(sys_root, dev)}
    assert sorted(adapters) == ["ttyACM0", "ttyUSB0"]
    ftdi, acm = adapters["ttyUSB0"], adapters["ttyACM0"]
    assert (ftdi.driver, ftdi.latency_timer_ms) == ("ftdi_sio", 16)
    assert [p.name for p in ftdi.by_id] == ["usb-FTDI_FT232R_A1B2C3-if00-port0"]
    assert len(ftdi.warnings) == 1 and "99-alice.rules" in ftdi.warnings[0]
    assert (acm.driver, acm.latency_timer_ms, acm.warnings) == ("cdc_acm", None, ())


def test_an_adapter_at_one_millisecond_gets_no_warning(tmp_path: Path) -> None:
    sys_root, dev = build_board(tmp_path)
    timer = sys_root / "bus" / "usb-serial" / "devices" / "ttyUSB0" / "latency_timer"
    timer.write_text("1\n")
    ftdi = next(a for a in list_serial_adapters(sys_root, dev) if a.device.name == "ttyUSB0")
    assert (ftdi.latency_timer_ms, ftdi.warnings) == (1, ())


def test_cameras_by_name_and_none_when_the_class_is_absent(tmp_path: Path) -> None:
    sys_root, dev = build_board(tmp_path)
    cameras = list_cameras(sys_root, dev)
    assert [(c.device, c.name) for c in cameras] == [(dev / "video0", "USB2.0 HD UVC WebCam")]
    assert list_cameras(tmp_path / "empty", dev) == []
    assert list_serial_adapters(tmp_path / "empty", dev) == []
