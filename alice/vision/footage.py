"""Recorded footage, frame by frame: every frame of a video file or of an image folder.

Unlike ``OpenCvCamera`` (newest frame only, real time), this yields every frame in order,
for offline checks such as ``alice track``. ``t_s`` is the frame's position in the video
(``CAP_PROP_POS_MSEC``, or index / fps) or the index / fps for an image folder.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from alice.errors import InputFileError
from alice.messages import Frame
from alice.vision.template import IMAGE_SUFFIXES


def image_folder_frames(folder: Path, fps: float = 30.0) -> Iterator[Frame]:
    """The folder's images in name order; an unreadable image is an error naming it."""
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not paths:
        raise InputFileError(
            f"image folder {str(folder)!r} holds no images ({', '.join(IMAGE_SUFFIXES)})"
        )
    for index, path in enumerate(paths):
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputFileError(f"image {str(path)!r} in the folder cannot be read as an image")
        yield Frame(np.asarray(image, dtype=np.uint8), index, index / fps)


def video_frames(path: Path) -> Iterator[Frame]:
    """Every frame of a video file; a file OpenCV cannot decode is an error naming it."""
    if path.stat().st_size == 0:
        raise InputFileError(f"video file {str(path)!r} is empty")
    cap = cv2.VideoCapture(str(path))
    try:
        ok, image = cap.read() if cap.isOpened() else (False, None)
        if not ok or image is None:
            raise InputFileError(
                f"video file {str(path)!r} cannot be decoded by OpenCV; "
                f"expected a video (AVI/MJPG, MP4…) with at least one frame"
            )
        fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        index = 0
        while ok and image is not None:
            yield Frame(np.asarray(image, dtype=np.uint8), index, index / fps)
            index += 1
            ok, image = cap.read()
    finally:
        cap.release()


def footage_frames(source: str) -> Iterator[Frame]:
    """Frames of a video file or an image folder named by ``source``."""
    path = Path(source)
    if not path.exists():
        raise InputFileError(f"footage {source!r} does not exist; give a video file or a folder")
    if path.is_dir():
        return image_folder_frames(path)
    return video_frames(path)
