"""``/view`` in a real headless Chromium (driven by Playwright) against ``alice run --sim``:
the camera stream shows, and the four plots fill and redraw as telemetry arrives.

Needs Chromium from the system's packages (``apt-get install -y chromium``; Playwright's own
browser download is not used). Without it this test FAILS and says how to install it.
The screenshot goes to ``build/view-plots.png``; with ``ALICE_UPDATE_DOCS_IMG=1`` also to
``docs/img/view-plots.png``, the picture the docs show.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from tests.monitor.conftest import SimRobot, free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("ALICE_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
JS_TIMEOUT_MS = 60_000


def _browser_or_fail() -> str:
    if not Path(CHROMIUM).is_file():
        pytest.fail(
            f"headless Chromium not found at {CHROMIUM}: install it with "
            "`apt-get install -y chromium` (or point ALICE_CHROMIUM at a Chromium binary)"
        )
    return CHROMIUM


def test_view_shows_the_stream_and_its_plots_update(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    browser_path = _browser_or_fail()
    robot = SimRobot(
        tmp_path,
        "view",
        {"listen": [f"tcp/127.0.0.1:{free_port()}"]},
        ALICE_LEARNING__T_MIN="60",
        ALICE_LEARNING__T_MAX="90",
    )
    try:
        robot.wait_ready()
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=browser_path, args=["--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 960})
            page.goto(f"{robot.url}/view")
            page.wait_for_function("window.aliceView.frames >= 3", timeout=JS_TIMEOUT_MS)
            assert page.evaluate("window.aliceView.width") == 640
            page.wait_for_function("window.aliceCharts.error >= 5", timeout=JS_TIMEOUT_MS)
            first = page.evaluate("({...window.aliceCharts})")
            error_png = page.evaluate("document.getElementById('plot-error').toDataURL()")
            page.wait_for_function(
                "window.aliceCharts.episodes >= 3 && window.aliceCharts.p99 >= 2",
                timeout=JS_TIMEOUT_MS,
            )
            page.wait_for_timeout(600)  # one more redraw with the newest points
            later = page.evaluate("({...window.aliceCharts})")
            assert later["draws"] > first["draws"]
            assert later["error"] > first["error"] and later["lateness"] > first["lateness"]
            assert page.evaluate("document.getElementById('plot-error').toDataURL()") != error_png
            blank = page.evaluate(
                "(() => { const c = document.createElement('canvas');"
                " const r = document.getElementById('plot-rms');"
                " c.width = r.width; c.height = r.height; return c.toDataURL(); })()"
            )
            for plot in ("plot-rms", "plot-learning", "plot-lateness"):
                assert page.evaluate(f"document.getElementById('{plot}').toDataURL()") != blank
            # The frames are the camera's own JPEGs (forwarded, undrawn): the page draws the
            # box of each frame at the place the robot's locator found the target in it.
            page.wait_for_function(
                "window.aliceView.drawnByPage >= 3 && window.aliceView.box !== null",
                timeout=JS_TIMEOUT_MS,
            )
            # the 3×3 pixels around the middle of the box's top edge: the stroke may fall
            # between pixel rows and be blended with the image in any one of them
            pixels = page.evaluate(
                "(() => { const [x, y, w, h] = window.aliceView.box;"
                " const g = document.getElementById('view').getContext('2d');"
                " const d = g.getImageData(Math.round(x + w / 2) - 1, Math.round(y) - 1, 3, 3)"
                ".data; const out = [];"
                " for (let i = 0; i < d.length; i += 4) out.push([d[i], d[i + 1], d[i + 2]]);"
                " return out; })()"
            )
            green = any(p[1] > 200 and p[0] < 120 for p in pixels)
            red = any(p[0] > 200 and p[1] < 120 for p in pixels)
            assert green or red, pixels  # the box's top edge is drawn (red while lost)
            rows = page.inner_text("#status")
            assert "controller" in rows and "last_episode" not in rows  # objects stay out
            shot = ROOT / "build" / "view-plots.png"
            shot.parent.mkdir(exist_ok=True)
            page.screenshot(path=str(shot), full_page=True)
            browser.close()
        if os.environ.get("ALICE_UPDATE_DOCS_IMG") == "1":
            shutil.copyfile(shot, ROOT / "docs" / "img" / "view-plots.png")
    finally:
        robot.close()
