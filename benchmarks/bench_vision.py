"""Vision benchmark: per-frame cost from a 640×480 BGR frame to a located target.

Run:  .venv/bin/python benchmarks/bench_vision.py [--repeats N] [--json OUT]

Single-threaded (cv2.setNumThreads(1)). Every figure is a median over N interleaved repeats;
the pipeline (``TemplateLocator.locate``) and the bare cv2 calls it is built from are
timed alternately in the same loop, so machine load hits both alike. The frame is a real
SimCamera render with a 40×40 template cut around the target.
"""

from __future__ import annotations

import argparse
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
from alice.messages import Frame
from alice.sim.sim_camera import SimCamera, SimCameraSettings
from alice.vision.grey_level_locator import GreyLevelLocator
from alice.vision.preprocess import decimate, to_grey
from alice.vision.ssd import SsdMethod, resolve_method, ssd_surface
from alice.vision.template import Region, lock_on
from alice.vision.template_locator import TemplateLocator, trim_to_factor

Timed = Callable[[], object]


def median_us(fns: dict[str, Timed], repeats: int) -> dict[str, float]:
    """Median wall time (µs) of each function, calls interleaved round-robin."""
    samples: dict[str, list[float]] = {name: [] for name in fns}
    for fn in fns.values():  # warm up
        fn()
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter_ns()
            fn()
            samples[name].append((time.perf_counter_ns() - start) / 1000.0)
    return {name: statistics.median(v) for name, v in samples.items()}


def bare_pipeline(image: np.ndarray, template: np.ndarray, k: int) -> Timed:
    """The cv2 calls ``locate`` is built from, with no Python around them."""
    h, w = image.shape[:2]
    method = resolve_method(SsdMethod.AUTO, template.shape[1], template.shape[0])
    th, tw = template.shape
    tf = template.astype(np.float32)

    def run() -> object:
        g = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        f = 1
        while f < k:
            f *= 2
            g = cv2.resize(g, (w // f, h // f), interpolation=cv2.INTER_AREA)
        vh, vw = g.shape[0] - th + 1, g.shape[1] - tw + 1
        if method == SsdMethod.FILTER2D_BOX:
            full = cv2.filter2D(
                g.astype(np.float32), cv2.CV_32F, tf, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT
            )
            corr = full[:vh, :vw]
        else:
            corr = cv2.matchTemplate(g, template, cv2.TM_CCORR)
        box = cv2.sqrBoxFilter(g, cv2.CV_32F, (tw, th), anchor=(0, 0), normalize=False)
        ssd = cv2.addWeighted(box[:vh, :vw], 1.0, corr, -2.0, 0.0)
        return cv2.minMaxLoc(ssd)

    return run


def bench_locate(frame: Frame, repeats: int) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    template = lock_on(frame.image, Region(300, 220, 40, 40))
    for k in (1, 2, 4):
        n = repeats if k == 4 else max(50, repeats // (8 if k == 1 else 3))
        locator = TemplateLocator(template, k)
        windowed = TemplateLocator(template, k, search_radius_px=max(2, 16 // k))
        windowed.locate(frame)
        grey_loc = GreyLevelLocator(template, k)
        t = decimate(np.ascontiguousarray(trim_to_factor(template, k)), k)
        times = median_us(
            {
                "locate": lambda loc=locator: loc.locate(frame),
                "bare": bare_pipeline(frame.image, t, k),
                "windowed": lambda loc=windowed: loc.locate(frame),
                "grey_level": lambda loc=grey_loc: loc.locate(frame),
            },
            n,
        )
        method = resolve_method(SsdMethod.AUTO, t.shape[1], t.shape[0]).name
        rows.append({"factor": k, "repeats": n, "auto_method": method, **times})
    return rows


def bench_methods(frame: Frame, repeats: int) -> list[dict[str, object]]:
    rows: list[dict[str, object]] = []
    template = lock_on(frame.image, Region(300, 220, 40, 40))
    grey = to_grey(frame.image)
    for k in (1, 2, 4):
        n = repeats if k == 4 else max(50, repeats // (8 if k == 1 else 3))
        img = decimate(grey, k)
        t = decimate(np.ascontiguousarray(trim_to_factor(template, k)), k)
        fns: dict[str, Timed] = {
            "matchTemplate TM_SQDIFF": lambda i=img, tt=t: cv2.matchTemplate(i, tt, cv2.TM_SQDIFF),
            "matchTemplate TM_CCORR": lambda i=img, tt=t: cv2.matchTemplate(i, tt, cv2.TM_CCORR),
        }
        for m in (SsdMethod.SQDIFF, SsdMethod.CCORR_BOX, SsdMethod.FILTER2D_BOX):
            fns[f"ssd_surface {m.name}"] = lambda i=img, tt=t, mm=m: ssd_surface(i, tt, mm)
        rows.append({"factor": k, "template_px": f"{t.shape[1]}×{t.shape[0]}", **median_us(fns, n)})
    return rows


def bench_preprocess(frame: Frame, repeats: int) -> dict[str, float]:
    grey = to_grey(frame.image)
    return median_us(
        {
            "cvtColor BGR→grey": lambda: cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY),
            "decimate ×2": lambda: decimate(grey, 2),
            "decimate ×4 (cascade)": lambda: decimate(grey, 4),
            "resize INTER_AREA ÷4 (one call)": lambda: cv2.resize(
                grey, (160, 120), interpolation=cv2.INTER_AREA
            ),
            "decimate ×8 (cascade)": lambda: decimate(grey, 8),
            "resize INTER_AREA ÷8 (one call)": lambda: cv2.resize(
                grey, (80, 60), interpolation=cv2.INTER_AREA
            ),
        },
        repeats,
    )


def bench_render(repeats: int) -> dict[str, float]:
    variants = {
        "clean": SimCameraSettings(),
        "noise σ=4": SimCameraSettings(noise_sigma=4.0),
        "drift 0.2": SimCameraSettings(drift_gain=0.2),
        "noise + drift + blur σ=1": SimCameraSettings(
            noise_sigma=4.0, drift_gain=0.2, blur_sigma_px=1.0
        ),
    }
    fns: dict[str, Timed] = {}
    for name, settings in variants.items():
        cam = SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0), settings, ManualClock())
        fns[name] = lambda c=cam: c.render((13.0, -7.0), (40.3, 20.6), 1.0)
    return median_us(fns, max(50, repeats // 4))


def print_report(results: dict[str, Any]) -> None:
    """The figures as Markdown, ready for docs/BENCHMARKS.md."""
    before, after = results["load_avg_before"][0], results["load_avg_after"][0]
    print(f"# {results['machine']}; load avg before {before:.2f}, after {after:.2f}")
    print("\nlocate (median µs), 640×480 BGR → Target, 40×40 template")
    head = ("decimation", "SSD method (auto)", "locate", "bare cv2 calls", "ratio", "windowed")
    print("| " + " | ".join((*head, "grey-level")) + " |")
    print("|---" * (len(head) + 1) + "|")
    for r in results["locate"]:
        cells = (
            f"×{r['factor']}",
            r["auto_method"],
            f"{r['locate']:.0f}",
            f"{r['bare']:.0f}",
            f"{r['locate'] / r['bare']:.2f}",
            f"{r['windowed']:.0f}",
            f"{r['grey_level']:.0f}",
        )
        print("| " + " | ".join(cells) + " |")
    print("\nSSD surface only (median µs), on the decimated grey image")
    for r in results["ssd_methods"]:
        listing = ", ".join(f"{k} {v:.0f}" for k, v in r.items() if isinstance(v, float))
        print(f"- ×{r['factor']} (template {r['template_px']}): {listing}")
    for title, key in (("preprocessing", "preprocess"), ("SimCamera.render 640×480", "render")):
        print(f"\n{title} (median µs)")
        for name, v in results[key].items():
            print(f"- {name}: {v:.0f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=2000)
    parser.add_argument("--json", help="also write the figures here")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    cam = SimCamera(lambda: (0.0, 0.0), lambda: (0.0, 0.0), SimCameraSettings(), ManualClock())
    frame = Frame(cam.render((0.0, 0.0), (0.0, 0.0), 0.0), 1, 0.0)
    machine = (
        f"{platform.machine()} {os.cpu_count()} CPU, Python {platform.python_version()}, "
        f"OpenCV {cv2.__version__}, numpy {np.__version__}"
    )
    results: dict[str, Any] = {"machine": machine, "load_avg_before": os.getloadavg()}
    results["locate"] = bench_locate(frame, args.repeats)
    results["ssd_methods"] = bench_methods(frame, args.repeats)
    results["preprocess"] = bench_preprocess(frame, args.repeats)
    results["render"] = bench_render(args.repeats)
    results["load_avg_after"] = os.getloadavg()
    print_report(results)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(results, f, indent=2)


if __name__ == "__main__":
    main()
