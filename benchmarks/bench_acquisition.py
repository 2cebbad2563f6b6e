"""Acquisition-route benchmark: per-frame cost from what a camera delivers to grey ÷k.

Run:  .venv/bin/python benchmarks/bench_acquisition.py [--frames N] [--size 640x480]
      [--factors 2,4,8] [--quality 80] [--threads 1] [--json OUT]

For each delivered format (MJPG at ``--quality``, YUYV, BGR) it times, per frame, the
reference route (full decode → BGR → grey → INTER_AREA halvings: ``reference_grey``) and
alice's route (``delivered_frame`` + ``grey_for``: the buffer checks included), plus
alternatives considered. Frames are distinct SimCamera renders with sensor noise (every
JPEG differs, as a camera's do), cycled; routes are timed interleaved round-robin on the
same frame so machine load hits all alike; figures are medians over ``--frames`` frames.
The largest difference to the reference route (grey levels) is printed beside each route.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from alice.clock import ManualClock
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.vision.acquisition import PixelFormat, delivered_frame, grey_for, reference_grey
from alice.vision.preprocess import decimate

Route = Callable[[np.ndarray], np.ndarray]
_LUT = np.clip(np.rint((np.arange(256) - 16) * 255.0 / 219.0), 0, 255).astype(np.uint8)
_REDUCED = {2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4}
_REDUCED[8] = cv2.IMREAD_REDUCED_GRAYSCALE_8


def routes(fmt: PixelFormat, size: tuple[int, int], k: int) -> dict[str, Route]:
    """Reference first, then alice's route, then the alternatives, for one format."""

    def frame(raw: np.ndarray) -> Any:
        return delivered_frame(raw, fmt, size, 1, 0.0)

    out: dict[str, Route] = {
        "reference: full decode → grey → INTER_AREA": lambda raw: reference_grey(frame(raw), k),
        "alice (delivered_frame + grey_for)": lambda raw: grey_for(frame(raw), k),
    }
    if fmt == PixelFormat.MJPG:
        out["imdecode GRAYSCALE full → INTER_AREA"] = lambda raw: decimate(
            cv2.imdecode(raw, cv2.IMREAD_GRAYSCALE), k
        )
        out[f"bare imdecode REDUCED_GRAYSCALE_{k}"] = lambda raw: cv2.imdecode(raw, _REDUCED[k])
    elif fmt == PixelFormat.YUYV:
        out["cvtColor YUV2GRAY_YUYV → INTER_AREA → LUT"] = lambda raw: cv2.LUT(
            decimate(cv2.cvtColor(raw, cv2.COLOR_YUV2GRAY_YUYV), k), _LUT
        )
        out["Y plane, no LUT (wrong levels)"] = lambda raw: decimate(
            np.ascontiguousarray(raw[:, :, 0]), k
        )
    return out


def bench(
    raws: list[np.ndarray], fns: dict[str, Route], n_frames: int
) -> dict[str, dict[str, float]]:
    samples: dict[str, list[float]] = {name: [] for name in fns}
    worst: dict[str, int] = dict.fromkeys(fns, 0)
    for fn in fns.values():  # warm up
        fn(raws[0])
    for i in range(n_frames):
        raw = raws[i % len(raws)]
        outs = {}
        for name, fn in fns.items():
            start = time.perf_counter_ns()
            outs[name] = fn(raw)
            samples[name].append((time.perf_counter_ns() - start) / 1e6)
        if i < len(raws):  # accuracy once per distinct frame
            ref = outs[next(iter(fns))].astype(int)
            for name, out in outs.items():
                worst[name] = max(worst[name], int(np.abs(out.astype(int) - ref).max()))
    return {
        name: {"median_ms": statistics.median(v), "max_diff": worst[name]}
        for name, v in samples.items()
    }


def deliver(cam: SimCamera, fmt: PixelFormat, quality: int, n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        bgr = cam.render((0.0, 0.0), (float(i % 13), float(-(i % 7))), 0.0)
        if fmt == PixelFormat.MJPG:
            ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, quality])
            assert ok
            out.append(buf.reshape(1, -1))
        elif fmt == PixelFormat.YUYV:
            out.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_YUYV))
        else:
            out.append(bgr)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=1000, help="frames timed per route")
    parser.add_argument("--distinct", type=int, default=30, help="distinct frames, cycled")
    parser.add_argument("--size", default="640x480")
    parser.add_argument("--factors", default="4", help="decimation factors, e.g. 2,4,8")
    parser.add_argument("--quality", type=int, default=80, help="JPEG quality of the MJPG")
    parser.add_argument("--threads", type=int, default=1, help="cv2.setNumThreads")
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    w, h = (int(v) for v in args.size.split("x"))
    settings = SimCameraSettings(width_px=w, height_px=h, noise_sigma=3.0)
    cam = SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0), settings, ManualClock())
    results: dict[str, Any] = {
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.machine()} {os.cpu_count()} CPU, Python "
        f"{platform.python_version()}, OpenCV {cv2.__version__} ({args.threads} thread)",
        "load_avg_before": os.getloadavg(),
        "routes": [],
    }
    for fmt in (PixelFormat.MJPG, PixelFormat.YUYV, PixelFormat.BGR):
        raws = deliver(cam, fmt, args.quality, args.distinct)
        size_note = f"{raws[0].size / 1024:.0f} KiB" if fmt == PixelFormat.MJPG else ""
        for k in (int(v) for v in args.factors.split(",")):
            figures = bench(raws, routes(fmt, (w, h), k), args.frames)
            results["routes"].append(
                {"format": fmt.name, "factor": k, "buffer": size_note, "figures": figures}
            )
    results["load_avg_after"] = os.getloadavg()
    print_report(results, args)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)


def print_report(results: dict[str, Any], args: argparse.Namespace) -> None:
    before, after = results["load_avg_before"][0], results["load_avg_after"][0]
    print(f"# {results['date']}, {results['machine']}; load avg {before:.2f} → {after:.2f}")
    print(f"# {args.size}, {args.frames} frames per route, MJPG quality {args.quality}")
    print("| delivered | ÷k | route | median ms/frame | × reference | max Δ grey |")
    print("|---|---|---|---|---|---|")
    for r in results["routes"]:
        figures = r["figures"]
        ref = next(iter(figures.values()))["median_ms"]
        fmt = r["format"] + (f" ({r['buffer']})" if r["buffer"] else "")
        for name, f in figures.items():
            cells = (fmt, f"{r['factor']}", name, f"{f['median_ms']:.3f}")
            print("| " + " | ".join(cells) + f" | {f['median_ms'] / ref:.2f} | {f['max_diff']} |")


if __name__ == "__main__":
    main()
