"""What one ``GET /status`` costs the daemon's event loop, three ways, in the same run.

    .venv/bin/python benchmarks/bench_status.py [--seconds 4] [--repeats 3]

The control API over a constant robot (``bench_api.BenchRobot``) in this process, on uvloop;
a client process asks ``GET /status`` back to back over one keep-alive connection. Server CPU
(this process's ``time.process_time``) divided by the requests answered:

* ``fastapi + h11`` — the FastAPI route: the whole middleware chain, routing and dependency
  solving, and uvicorn's pure-Python HTTP parser;
* ``fastapi + httptools`` — the same route, uvicorn's C parser;
* ``hot read + httptools`` — what the daemon does now: ``HotReads`` answers ahead of FastAPI.

All three send the same pre-serialised snapshot (the FastAPI route answers from it too), so
the differences are the framework and the parser alone; building the ``Status`` model and
its JSON is on top of the FastAPI figures for a route that does it per request.

Variants are interleaved, repeat by repeat, so machine load hits them alike; medians.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import platform
import statistics
import subprocess
import sys
import time

import uvloop
from bench_api import CLIENT, TOKEN, BenchRobot

from alice.api.app import build_server, create_app
from alice.api.models import ApiSettings

VARIANTS = ("fastapi + h11", "fastapi + httptools", "hot read + httptools")


async def one(variant: str, seconds: float) -> tuple[float, float]:
    """(server CPU ms per request, requests per second) for one window."""
    settings = ApiSettings(host="127.0.0.1", port=0)
    app = create_app(BenchRobot(), settings)
    server = build_server(app, settings)
    if variant.startswith("fastapi"):
        server.config.app = app  # without the hot-read layer in front
    server.config.http = "h11" if variant.endswith("h11") else "httptools"
    task = asyncio.create_task(server.serve([server.bind()]))
    while not server.started:
        await asyncio.sleep(0.01)
    url = f"http://127.0.0.1:{server.bound_port}"
    start_at = time.monotonic() + 1.5  # the client's start-up falls outside the window
    client = await asyncio.create_subprocess_exec(
        sys.executable, "-c", CLIENT, url, str(seconds), "0", str(start_at), stdout=subprocess.PIPE
    )
    await asyncio.sleep(max(0.0, start_at - time.monotonic()))
    cpu0 = time.process_time()
    out, _ = await client.communicate()
    cpu_s = time.process_time() - cpu0
    answer = json.loads(out)
    server.should_exit = True
    await task
    return 1e3 * cpu_s / answer["n"], answer["rate_hz"]


async def main(seconds: float, repeats: int) -> None:
    results: dict[str, list[tuple[float, float]]] = {v: [] for v in VARIANTS}
    for _ in range(repeats):
        for variant in VARIANTS:
            results[variant].append(await one(variant, seconds))
    base = statistics.median(ms for ms, _ in results[VARIANTS[0]])
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cpu, Python {platform.python_version()}"
    )
    print(f"load average {os.getloadavg()}; {repeats} × {seconds:g} s per variant, interleaved\n")
    print("| variant | server CPU per request (median) | all repeats | requests/s | ÷ first |")
    print("|---|---|---|---|---|")
    for variant, runs in results.items():
        ms = statistics.median(m for m, _ in runs)
        every = " ".join(f"{m:.3f}" for m, _ in runs)
        rate = statistics.median(r for _, r in runs)
        print(f"| {variant} | {ms:.3f} ms | {every} | {rate:.0f} | {ms / base:.2f}× |")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--repeats", type=int, default=3)
    opts = parser.parse_args()
    os.environ.setdefault("ALICE_API_TOKEN", TOKEN)
    uvloop.run(main(opts.seconds, opts.repeats))
