"""``alice track``: run a locator over footage or a camera and write one CSV row per frame."""

from __future__ import annotations

import argparse
import asyncio
import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from alice.errors import ConfigError, InputFileError
from alice.messages import Frame, Target
from alice.vision.footage import footage_frames
from alice.vision.grey_level_locator import GreyLevelLocator
from alice.vision.locator import Locator
from alice.vision.opencv_camera import OpenCvCamera
from alice.vision.preprocess import DECIMATION_FACTORS, to_full_px
from alice.vision.sources import SourceKind, parse_source
from alice.vision.template import Region, Template, load_template, lock_on, save_template
from alice.vision.template_locator import TemplateLocator

CSV_HEADER = ("frame", "t_s", "x_px", "y_px", "score", "lost", "ms")


def build_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Locate a template in every frame of a video file, an image folder or a "
        "camera; write one CSV row per frame and print a timing summary.",
    )
    p.add_argument("source", help="video file, image folder, camera index, /dev path or URL")
    p.add_argument("--template", type=Path, help="template image file (else lock on, see below)")
    p.add_argument(
        "--lock-on",
        metavar="X,Y,W,H",
        help="cut the template from the first frame at this region (full-resolution pixels); "
        "'centre' takes the central 40×40",
    )
    p.add_argument("--save-template", type=Path, help="write the acquired template here")
    p.add_argument(
        "--method",
        choices=("ssd", "zssd", "grey"),
        default="ssd",
        help="ssd (the paper's), zssd (zero-mean SSD: ignores brightness changes), grey (ssd)",
    )
    p.add_argument("--decimate", type=int, default=4, help="decimation factor 1, 2, 4 or 8 (4)")
    p.add_argument("--search-radius", type=int, help="SSD: search near the last position first")
    p.add_argument("--csv", type=Path, help="write the per-frame CSV here ('-' for stdout)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames (camera: 300)")
    p.add_argument(
        "--wait-ms",
        type=float,
        default=5000.0,
        help="camera: give up when no fresh frame arrives for this long (5000)",
    )
    return p


def parse_region(text: str) -> Region | None:
    """``x,y,w,h`` → Region; ``centre`` → None (the default centre region)."""
    if text.strip().lower() in {"centre", "center"}:
        return None
    parts = text.split(",")
    try:
        x, y, w, h = (int(v) for v in parts)
    except ValueError:
        raise ConfigError(
            f"--lock-on expects X,Y,W,H as four integers or 'centre'; got {text!r}"
        ) from None
    return Region(x, y, w, h)


def check_args(args: argparse.Namespace) -> None:
    """Reject bad options before any file is opened."""
    if args.template is None and args.lock_on is None:
        raise ConfigError("give --template FILE, or --lock-on X,Y,W,H|centre to cut one")
    if args.decimate not in DECIMATION_FACTORS:
        allowed = ", ".join(map(str, DECIMATION_FACTORS))
        raise ConfigError(f"--decimate must be one of {allowed}; got {args.decimate}")
    if args.max_frames is not None and args.max_frames < 1:
        raise ConfigError(f"--max-frames must be ≥ 1; got {args.max_frames}")
    if args.wait_ms <= 0:
        raise ConfigError(f"--wait-ms must be > 0; got {args.wait_ms}")
    if args.search_radius is not None and args.search_radius < 1:
        raise ConfigError(f"--search-radius must be ≥ 1 processed pixel; got {args.search_radius}")


def make_locator(args: argparse.Namespace, template: Template) -> Locator:
    if args.method == "grey":
        return GreyLevelLocator(template, args.decimate)
    return TemplateLocator(
        template,
        args.decimate,
        search_radius_px=args.search_radius,
        zero_mean=args.method == "zssd",
    )


@dataclass
class Summary:
    frames: int = 0
    lost: int = 0
    ms: list[float] | None = None

    def add(self, target: Target, ms: float) -> None:
        self.frames += 1
        self.lost += int(target.lost)
        if self.ms is None:
            self.ms = []
        self.ms.append(ms)

    def text(self) -> str:
        if not self.ms:
            return "no frames"
        ms = np.asarray(self.ms)
        median, p99 = float(np.median(ms)), float(np.percentile(ms, 99))
        fps = 1000.0 / float(ms.mean())
        return (
            f"{self.frames} frames, {self.lost} lost; locate median {median:.3f} ms, "
            f"p99 {p99:.3f} ms ({fps:.0f} fps of locating)"
        )


class TrackRun:
    """Locates in each frame fed to it, writes the CSV row, and keeps the summary."""

    def __init__(self, args: argparse.Namespace, out: TextIO | None) -> None:
        self._args = args
        self._writer = csv.writer(out) if out is not None else None
        if self._writer is not None:
            self._writer.writerow(CSV_HEADER)
        self._locator: Locator | None = None
        self.summary = Summary()

    def feed(self, frame: Frame) -> bool:
        """Process one frame; return False once ``--max-frames`` frames are done."""
        if self._locator is None:
            self._locator = make_locator(self._args, acquire_template(self._args, frame))
        start_s = time.perf_counter()
        target = self._locator.locate(frame)
        ms = (time.perf_counter() - start_s) * 1000.0
        self.summary.add(target, ms)
        if self._writer is not None:
            k = self._locator.factor
            self._writer.writerow(
                (
                    frame.seq,
                    f"{frame.t_s:.6f}",
                    f"{to_full_px(target.x_px, k):.3f}",
                    f"{to_full_px(target.y_px, k):.3f}",
                    f"{target.score:.4f}",
                    int(target.lost),
                    f"{ms:.4f}",
                )
            )
        limit = self._args.max_frames
        return limit is None or self.summary.frames < limit


def acquire_template(args: argparse.Namespace, first: Frame) -> Template:
    if args.template is not None:
        template = load_template(args.template)
    else:
        template = lock_on(first.image, parse_region(args.lock_on))
    if args.save_template is not None:
        save_template(template, args.save_template)
    return template


async def track_camera(source: str, run: TrackRun, wait_ms: float) -> None:
    """Feed a live camera's frames (each newer than the last, ≤ 100 ms old) until done."""
    async with OpenCvCamera(source) as cam:
        seq = 0
        while True:
            frame = await cam.wait_frame(seq, max_age_ms=100.0, timeout_ms=wait_ms)
            seq = frame.seq
            if not run.feed(frame):
                return


def open_csv(path: Path | None) -> TextIO | None:
    if path is None:
        return None
    if str(path) == "-":
        return sys.stdout
    try:
        return path.open("w", newline="", encoding="utf-8")
    except OSError as exc:
        raise InputFileError(f"cannot write CSV {str(path)!r}: {exc.strerror}") from None


def run(args: argparse.Namespace) -> int:
    check_args(args)
    source = None if Path(args.source).is_dir() else parse_source(args.source)
    live = source is not None and source.kind != SourceKind.FILE
    if live and args.max_frames is None:
        args.max_frames = 300
    out = open_csv(args.csv)
    try:
        tracking = TrackRun(args, out)
        if live:
            asyncio.run(track_camera(args.source, tracking, args.wait_ms))
        else:
            for frame in footage_frames(args.source):
                if not tracking.feed(frame):
                    break
    finally:
        if out is not None and out is not sys.stdout:
            out.close()
    print(f"alice track: {args.source}: {tracking.summary.text()}", file=sys.stderr)
    return 0
