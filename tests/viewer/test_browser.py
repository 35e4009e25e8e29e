"""The bundled web viewer serves a replayed recording on localhost; headless Chromium shows the hand and series.

    .venv/bin/pytest -q -m browser tests/viewer/test_browser.py

Needs Debian's `chromium` (/usr/bin/chromium) and the `playwright` Python
package (no browser download: it drives the system Chromium). WebGL runs on
SwiftShader; the first full frame takes ~15-20 s, so screenshots are polled
until two in a row are the same (bounded by a timeout). The screenshot is
kept in the test's tmp dir and its path printed.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from deploy.procs import free_port
from recorder.read import Recording
from recorder.rrd import APPLICATION_ID
from viewer.blueprint import blueprint
from viewer.cli import web_server
from viewer.convert import convert
from viewer.synth import write_session

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
STABLE_TIMEOUT_S = 120.0
SIZE = (1600, 1000)

pytestmark = pytest.mark.browser


def _colourful(png: bytes) -> float:
    """Share of strongly coloured pixels (pads, series lines) in a screenshot: the loading screen has none."""
    import io

    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int16)
    sat = a.max(axis=2) - a.min(axis=2)
    return float((sat > 80).mean())


def test_web_viewer_shows_hand_and_series(tmp_path: Path) -> None:
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium is not installed (/usr/bin/chromium): apt-get install chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    pytest.importorskip("PIL", reason="Pillow is not installed (reads the screenshot)")
    mcap = tmp_path / "demo.mcap"
    write_session(mcap, duration_s=12.0)
    grpc_port, web_port = free_port(), free_port()
    with web_server("127.0.0.1", grpc_port, web_port) as (grpc, url):
        rec = rr.RecordingStream(APPLICATION_ID)
        rec.set_sinks(rr.GrpcSink(grpc))
        conv = convert(Recording(mcap), rec, episode=0)
        rec.send_blueprint(blueprint(sorted(conv.stats.rigs)))
        rec.flush()
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": SIZE[0], "height": SIZE[1]})
                page.goto(url, wait_until="load", timeout=60_000)
                shot, last, t_end = tmp_path / "viewer.png", None, time.monotonic() + STABLE_TIMEOUT_S
                while time.monotonic() < t_end:
                    page.wait_for_timeout(2000)  # a poll interval, not a guess: the loop ends on a stable frame
                    png = page.screenshot(path=str(shot))
                    digest = hashlib.sha256(png).hexdigest()
                    if digest == last and _colourful(png) > 0.002:
                        break
                    last = digest
                else:
                    pytest.fail(f"the web viewer did not settle within {STABLE_TIMEOUT_S:.0f} s (last: {shot})")
            finally:
                browser.close()
        rec.disconnect()
    print(f"screenshot: {shot}")
    assert _colourful(shot.read_bytes()) > 0.002, f"no hand or series drawn: {shot}"
