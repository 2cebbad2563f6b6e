"""The frame path: rate gate, annotation and JPEG encoding, the drop-when-busy worker."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from alice.clock import ManualClock
from alice.messages import Target
from alice.telemetry.frames import (
    FrameAnnotations,
    JpegFrameEncoder,
    LatestOnlyWorker,
    RateGate,
    encode_jpeg,
    render_frame,
)
from alice.telemetry.schema import TargetBox


def test_rate_gate_passes_every_third_frame_of_a_jittery_30fps_camera() -> None:
    clock = ManualClock(100.0)
    gate = RateGate(0.1, clock)
    admitted = []
    # 30 fps with ±1 ms jitter: frame k at k/30 s ± 0.001
    for k in range(90):
        jitter_s = 0.001 if k % 2 else -0.001
        target_s = 100.0 + k / 30 + jitter_s
        clock.advance(max(0.0, target_s - clock.now_s()))
        if gate.admit():
            admitted.append(k)
    # 3 s at 10 Hz = 30 frames, every third one: 0, 3, 6, ...
    assert admitted == list(range(0, 90, 3))


def test_rate_gate_never_exceeds_the_rate_for_a_faster_camera() -> None:
    clock = ManualClock()
    gate = RateGate(0.1, clock)
    n = sum(1 for _ in range(1000) if (clock.advance(0.001), gate.admit())[1])
    # 1 s of 1 kHz offers: at most 11 admitted (the first at t=0 then one per 0.1 s)
    assert 10 <= n <= 11


def test_rate_gate_is_due_does_not_consume() -> None:
    clock = ManualClock()
    gate = RateGate(0.5, clock)
    assert gate.is_due() and gate.is_due()
    assert gate.admit()
    assert not gate.is_due() and not gate.admit()
    clock.advance(0.5)
    assert gate.is_due() and gate.admit()


def test_render_frame_scales_and_draws_the_box_without_touching_the_input() -> None:
    image = np.zeros((480, 640, 3), np.uint8)
    box = TargetBox(x_px=100, y_px=200, width_px=40, height_px=20)
    out, scaled = render_frame(image, FrameAnnotations(1, 0.0, box), width_px=320)
    assert out.shape == (240, 320, 3)
    assert not image.any()  # the caller's frame is unchanged
    assert scaled == TargetBox(x_px=50, y_px=100, width_px=20, height_px=10)
    # the green rectangle's top edge passes through (60, 100) of the scaled image
    b, g, r = out[100, 60]
    assert g > 200 and r < 100 and b < 100
    # inside the box, away from the edges, nothing is drawn
    assert not out[105, 60].any()


def test_lost_target_is_drawn_red_and_grey_frames_become_bgr() -> None:
    grey = np.zeros((120, 160), np.uint8)
    box = TargetBox(x_px=10, y_px=10, width_px=30, height_px=30)
    out, _ = render_frame(grey, FrameAnnotations(1, 0.0, box, target_lost=True), width_px=0)
    assert out.shape == (120, 160, 3)
    _, g, r = out[10, 20]
    assert r > 200 and g < 100


@pytest.mark.parametrize(
    ("image", "fragment"),
    [
        (np.zeros((4, 4, 3), np.float32), "uint8"),
        (np.zeros((4, 4, 4), np.uint8), "H×W×3"),
        ([[1, 2]], "uint8"),
    ],
)
def test_render_frame_rejects_non_images(image: object, fragment: str) -> None:
    with pytest.raises(ValueError, match=fragment):
        render_frame(image, FrameAnnotations(0, 0.0), 0)  # type: ignore[arg-type]


def test_encoded_jpeg_decodes_to_the_rendered_size() -> None:
    rng = np.random.default_rng(1)
    image = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    encoded = JpegFrameEncoder(quality=80, width_px=320)(image, FrameAnnotations(3, 1.0))
    decoded = cv2.imdecode(np.frombuffer(encoded.jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (240, 320, 3)
    assert (encoded.width_px, encoded.height_px) == (320, 240)
    assert encoded.jpeg[:2] == b"\xff\xd8"
    # a lower quality gives a smaller file of the same noisy image
    assert len(encode_jpeg(image, 30)) < len(encode_jpeg(image, 90))


def test_annotations_from_a_processed_target() -> None:
    # processed image 160x120 from 640x480 (decimation 4): processed pixel 79.5 is the
    # centre between camera pixels 319 and 320, i.e. camera x = 79.5*4 + 1.5 = 319.5
    target = Target(79.5, 59.5, 0.9, False, 160, 120, frame_seq=7, t_s=2.5)
    ann = FrameAnnotations.from_target(target, (640, 480), (40, 30), label="q")
    assert ann.target == TargetBox(x_px=299.5, y_px=224.5, width_px=40, height_px=30)
    assert (ann.seq, ann.t_s, ann.score, ann.label) == (7, 2.5, 0.9, "q")


def test_worker_drops_items_offered_while_busy() -> None:
    started, release = threading.Event(), threading.Event()
    done: list[int] = []

    def job(item: int) -> None:
        started.set()
        release.wait(10)
        done.append(item)

    worker: LatestOnlyWorker[int] = LatestOnlyWorker(job, "test-worker")
    try:
        assert worker.try_submit(1)
        assert started.wait(10)
        assert [worker.try_submit(i) for i in range(2, 7)] == [False] * 5
        release.set()
        assert worker.wait_idle(10)
        assert worker.try_submit(7)
        assert worker.wait_idle(10)
    finally:
        worker.close()
    assert done == [1, 7]  # nothing offered while busy ran later: no queue


def test_worker_survives_a_failing_job_and_refuses_after_close() -> None:
    calls: list[int] = []

    def job(item: int) -> None:
        calls.append(item)
        if item == 1:
            raise RuntimeError("boom")

    worker: LatestOnlyWorker[int] = LatestOnlyWorker(job, "test-worker")
    assert worker.try_submit(1)
    assert worker.wait_idle(10)
    assert worker.try_submit(2)
    assert worker.wait_idle(10)
    worker.close()
    assert not worker.try_submit(3)
    assert calls == [1, 2]
