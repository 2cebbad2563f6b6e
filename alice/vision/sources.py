"""What a camera source string means: a device index, a device path, a file, or a URL."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

from alice.errors import InputFileError


class SourceKind(IntEnum):
    DEVICE_INDEX = 0  # "0", "1": a V4L2 device by number
    DEVICE_PATH = 1  # "/dev/video0", "/dev/v4l/by-id/…": may appear later (hot-plug)
    FILE = 2  # a video file
    URL = 3  # rtsp://, http://, …


@dataclass(frozen=True, slots=True)
class Source:
    """A parsed camera source; ``target`` is what ``cv2.VideoCapture`` is given."""

    text: str
    kind: SourceKind
    target: int | str

    @property
    def is_live(self) -> bool:
        """Devices and streams deliver frames in real time; files must be paced."""
        return self.kind != SourceKind.FILE


def parse_source(text: str) -> Source:
    """Classify ``text``; a file path must exist (device paths may appear later)."""
    stripped = text.strip()
    if not stripped:
        raise InputFileError("camera source is empty; give a device index, /dev path, file or URL")
    if stripped.isdigit():
        return Source(stripped, SourceKind.DEVICE_INDEX, int(stripped))
    if "://" in stripped:
        return Source(stripped, SourceKind.URL, stripped)
    if stripped.startswith("/dev/"):
        return Source(stripped, SourceKind.DEVICE_PATH, stripped)
    path = Path(stripped)
    if not path.exists():
        raise InputFileError(f"video source {stripped!r} does not exist; check the path")
    if not path.is_file():
        raise InputFileError(f"video source {stripped!r} is not a file")
    return Source(stripped, SourceKind.FILE, str(path))
