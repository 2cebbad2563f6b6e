"""The soak (``make soak``) in its 60 s CI form: ``benchmarks/soak.py`` against the real service.

The script fails by itself on errors, a non-zero exit after SIGTERM or RSS growth; this test
runs it as a process and also checks that its report shows the service doing its work the
whole time (steps, episodes, frames, answered requests); the gaps between frames are a
speed, reported by ``make soak`` (docs/BENCHMARKS.md), not asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

ROOT = Path(__file__).resolve().parents[2]
SOAK_S = 60


def test_soak_60s(tmp_path: Path) -> None:
    report_path = tmp_path / "soak.json"
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "soak.py"),
            "--seconds",
            str(SOAK_S),
            "--json",
            str(report_path),
            # a minute mostly shows the warm-up: judge growth loosely here, 4 MiB in make soak
            "--max-rss-growth-mib",
            "8",
        ],
        capture_output=True,
        text=True,
        timeout=200,
        check=False,
    )
    print(done.stdout)
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    report = json.loads(report_path.read_text(encoding="utf-8"))
    assert report["failures"] == [] and report["errors"] == []
    assert report["exit_code"] == 0
    assert report["seconds"] >= SOAK_S - 1
    # the service kept working: 30 fps camera, episodes of 20-40 steps, 10 Hz frames
    assert report["steps"] > 5 * SOAK_S
    assert report["episodes"] >= SOAK_S // 10
    assert report["frames"] > 2 * SOAK_S
    assert set(report["http"]) == {"200"} and report["http"]["200"] > 10 * SOAK_S
    # (the gaps between frames are a speed: `make soak` reports them, docs/BENCHMARKS.md)
    # RSS was sampled over the whole run
    samples = report["rss_samples"]
    assert len(samples) >= SOAK_S // 2 and samples[-1][0] >= SOAK_S - 5
    assert all(own > 0 for _, own, _ in samples)
