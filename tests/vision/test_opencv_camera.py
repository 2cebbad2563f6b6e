"""OpenCvCamera: real video files through cv2.VideoCapture, and scripted captures standing in
for a physical camera that stalls, freezes or vanishes."""

from __future__ import annotations

import asyncio
from pathlib import Path

import cv2
import numpy as np
import pytest

from alice.errors import DeviceError, InputFileError
from alice.vision.camera import CameraState
from alice.vision.opencv_camera import OpenCvCamera, OpenCvCameraSettings, check_format

FAST = {"stale_after_ms": 300.0, "backoff_initial_s": 0.02, "backoff_max_s": 0.1}


def write_video(path: Path, n: int, size: tuple[int, int] = (160, 120), fps: float = 200.0) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for i in range(n):
        img = np.full((size[1], size[0], 3), (i * 37) % 256, np.uint8)
        cv2.putText(img, str(i), (10, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.5, (255, 255, 255), 3)
        writer.write(img)
    writer.release()
    return path


async def collect(cam: OpenCvCamera, n: int, timeout_ms: float = 3000.0) -> list[int]:
    seqs, seq = [], 0
    for _ in range(n):
        frame = await cam.wait_frame(seq, timeout_ms=timeout_ms)
        assert frame.seq > seq
        seq = frame.seq
        seqs.append(seq)
    return seqs


async def test_video_file_frames_arrive_newest_first_and_eof_reopens(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", 8)
    async with OpenCvCamera(str(video), OpenCvCameraSettings(**FAST)) as cam:
        seqs = await collect(cam, 20)  # more than the file holds: needs reopening at EOF
        health = cam.health()
        frame = cam.read()
    assert seqs == sorted(seqs) and len(set(seqs)) == 20
    assert frame.image.shape == (120, 160, 3)
    assert health.reopen_count >= 2
    assert health.frames >= 20
    assert cam.health().state == CameraState.CLOSED


async def test_a_stalled_camera_is_detected_and_reopened(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    stalls = fake_capture(frames_factory(3), after="stall")
    healthy = fake_capture(frames_factory(100, start=100), after="stall")
    opener = scripted_opener([stalls, healthy])
    cam = OpenCvCamera("0", OpenCvCameraSettings(**FAST), opener=opener)
    async with cam:
        await cam.wait_frame(0, timeout_ms=3000.0)
        # the first capture gives frames 1–3 then hangs in read(): frame 4 can only come
        # from the second capture, opened after the stall is noticed
        frame = await cam.wait_frame(3, timeout_ms=3000.0)
        health = cam.health()
    assert frame.image[0, 0, 0] >= 100  # from the healthy capture
    assert opener.calls["n"] >= 2
    assert health.reopen_count >= 1


async def test_stall_state_and_error_are_visible(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    stuck = fake_capture(frames_factory(2), after="stall")
    opener = scripted_opener([stuck])  # every reopen gets the same stuck capture
    cam = OpenCvCamera("0", OpenCvCameraSettings(**FAST), opener=opener)
    async with cam:
        await cam.wait_frame(0, timeout_ms=3000.0)
        for _ in range(100):
            h = cam.health()
            if h.state == CameraState.STALE and "no new frame" in h.last_error:
                break
            await asyncio.sleep(0.02)
    assert h.state == CameraState.STALE
    assert "no new frame" in h.last_error


async def test_a_frozen_camera_is_detected_and_reopened(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    frozen = fake_capture(frames_factory(2), after="repeat")
    healthy = fake_capture(frames_factory(100, start=50), after="stall")
    opener = scripted_opener([frozen, healthy])
    settings = OpenCvCameraSettings(frozen_after_frames=5, **FAST)
    async with OpenCvCamera("0", settings, opener=opener) as cam:
        seq = 0
        seen = []
        while True:  # until a frame of the healthy capture (marked ≥ 50) arrives
            frame = await cam.wait_frame(seq, timeout_ms=3000.0)
            seq = frame.seq
            seen.append(frame)
            if frame.image[0, 0, 0] >= 50:
                break
    # The 2 distinct frames are published, the repeats are not (they would be acted on as
    # news); the 5th repeat declares the freeze and the reopened capture comes next.
    assert opener.calls["n"] >= 2
    # The healthy frame marked m is its capture's (m - 49)th, so its number tells how many
    # frames went out before the reopen: exactly the 2 distinct ones, no repeat.
    published_before_reopen = frame.seq - (int(frame.image[0, 0, 0]) - 49)
    assert published_before_reopen == 2
    assert all(f.image[0, 0, 0] < 2 for f in seen[:-1])  # only the two distinct ones before


async def test_frozen_state_is_reported(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    opener = scripted_opener([fake_capture(frames_factory(1), after="repeat")])
    settings = OpenCvCameraSettings(frozen_after_frames=3, **FAST)
    async with OpenCvCamera("0", settings, opener=opener) as cam:
        for _ in range(100):
            h = cam.health()
            if h.state == CameraState.FROZEN:
                break
            await asyncio.sleep(0.01)
    assert h.state == CameraState.FROZEN
    assert "repeated one frame" in h.last_error


async def test_a_vanished_device_keeps_retrying_and_says_why() -> None:
    cam = OpenCvCamera("/dev/video-alice-test-missing", OpenCvCameraSettings(**FAST))
    async with cam:
        with pytest.raises(DeviceError, match=r"no frame after #0 within 400 ms \(state VANISHED"):
            await cam.wait_frame(0, timeout_ms=400.0)
        h = cam.health()
    assert h.reopen_count >= 2
    assert "cannot be opened" in h.last_error
    with pytest.raises(DeviceError, match="no frame yet"):
        cam.read()


async def test_a_deleted_video_file_vanishes_and_recovers_when_restored(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", 4)
    backup = video.read_bytes()
    async with OpenCvCamera(str(video), OpenCvCameraSettings(**FAST)) as cam:
        first = await cam.wait_frame(0, timeout_ms=3000.0)
        video.unlink()
        for _ in range(200):
            if cam.health().state == CameraState.VANISHED:
                break
            await asyncio.sleep(0.01)
        assert cam.health().state == CameraState.VANISHED
        video.write_bytes(backup)
        later = await cam.wait_frame(first.seq + 4, timeout_ms=3000.0)
    assert later.seq > first.seq + 4


def test_a_missing_video_file_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(InputFileError, match=r"clip\.avi' does not exist"):
        OpenCvCamera(str(tmp_path / "clip.avi"))


def test_the_requested_size_and_rate_are_checked(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", 2, size=(320, 240), fps=25.0)
    cap = cv2.VideoCapture(str(video))
    try:
        check_format("clip", cap, OpenCvCameraSettings(width_px=320, height_px=240, fps=25.0))
        with pytest.raises(DeviceError, match=r"gives 320×240 frames, but 640×480 was requested"):
            check_format("clip", cap, OpenCvCameraSettings(width_px=640, height_px=480))
        with pytest.raises(DeviceError, match=r"runs at 25 fps, but 60 fps was requested"):
            check_format("clip", cap, OpenCvCameraSettings(fps=60.0))
    finally:
        cap.release()


async def test_a_format_mismatch_is_visible_in_health(tmp_path: Path) -> None:
    video = write_video(tmp_path / "clip.avi", 2, size=(320, 240))
    settings = OpenCvCameraSettings(width_px=640, height_px=480, **FAST)
    async with OpenCvCamera(str(video), settings) as cam:
        with pytest.raises(DeviceError, match="gives 320×240 frames"):
            await cam.wait_frame(0, timeout_ms=300.0)


async def test_a_frame_older_than_max_age_is_not_handed_out(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    opener = scripted_opener([fake_capture(frames_factory(2), after="stall")])
    settings = OpenCvCameraSettings(stale_after_ms=5000.0)
    async with OpenCvCamera("0", settings, opener=opener) as cam:
        newest = await cam.wait_frame(1, timeout_ms=3000.0)  # the second and last frame
        await asyncio.sleep(0.15)
        assert cam.read() is newest  # still the newest frame…
        with pytest.raises(DeviceError, match="younger than 50 ms"):
            await cam.wait_frame(0, max_age_ms=50.0, timeout_ms=100.0)  # …but too old
        again = await cam.wait_frame(0, max_age_ms=5000.0, timeout_ms=100.0)
    assert again is newest


async def test_readers_stuck_in_read_are_capped_and_reported(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    # every capture hangs in read() after one frame and is never released: each reopen
    # abandons one more reader thread, until the cap says the process cannot recover
    captures = [fake_capture(frames_factory(1, start=i), after="stall") for i in range(10)]
    opener = scripted_opener(captures)
    settings = OpenCvCameraSettings(max_stuck_readers=2, **FAST)
    async with OpenCvCamera("0", settings, opener=opener) as cam:
        for _ in range(300):
            h = cam.health()
            if "stuck inside read()" in h.last_error:
                break
            await asyncio.sleep(0.01)
        calls_at_cap = opener.calls["n"]
        await asyncio.sleep(0.3)
        for c in captures:
            c.release()  # let the abandoned threads finish
    assert "2 reader threads are stuck inside read()" in h.last_error
    assert h.state == CameraState.VANISHED
    assert calls_at_cap == 2 and opener.calls["n"] == 2  # no third open while capped


async def test_a_tap_gets_every_published_frame_on_the_reader_thread(
    fake_capture,
    scripted_opener,
    frames_factory,  # type: ignore[no-untyped-def]
) -> None:
    import threading

    from alice.messages import Frame
    from alice.vision.camera import TappableCamera

    opener = scripted_opener([fake_capture(frames_factory(12), after="stall")])
    got: list[tuple[int, int]] = []
    done = threading.Event()

    def tap(frame: Frame) -> None:
        got.append((frame.seq, threading.get_ident()))
        if frame.seq >= 12:
            done.set()

    cam = OpenCvCamera("0", OpenCvCameraSettings(**FAST), opener=opener)
    assert isinstance(cam, TappableCamera)
    cam.tap(tap)
    async with cam:
        assert await asyncio.to_thread(done.wait, 10)
        newest = cam.read()
    assert [seq for seq, _ in got] == list(range(1, 13))
    assert len({ident for _, ident in got}) == 1  # one reader session's thread…
    assert got[0][1] != threading.get_ident()  # …not the event loop's
    assert newest.seq == 12
