"""The bundled web viewer serves a replayed recording on localhost; headless Chromium shows a hand whose pads
change colour with force and finger panels with their node series.

    .venv/bin/pytest -q -m browser tests/viewer/test_browser.py

Needs Debian's `chromium` (/usr/bin/chromium) and the `playwright` Python
package (no browser download: it drives the system Chromium). WebGL runs on
SwiftShader; the first full frame takes ~15-20 s, so screenshots are polled
until two in a row are the same (bounded by a timeout). The viewer is one
canvas (no DOM text), so content is checked on pixels: the 3D hand is pinned
to the first glove frame, then to the frame of the firmest grasp (blueprint
`hand_at_s`), and the pads must turn from the 0 N blue to the scale's
warmer colours; each finger's θ and h panels (where the blueprint puts them
at this viewport) must show at least 3 of that finger's node colours as
lines. Screenshots stay in the test's tmp dir (paths printed), or in
$GLH_SCREENS when set.
"""

from __future__ import annotations

import colorsys
import hashlib
import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from deploy.procs import free_port
from protocol import codec
from protocol.topology import FINGERS
from recorder.read import Recording
from recorder.rrd import APPLICATION_ID, node_colors
from viewer.blueprint import FINGER_COLUMNS, blueprint
from viewer.cli import web_server
from viewer.convert import convert
from viewer.synth import write_session

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
         "--no-first-run", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
STABLE_TIMEOUT_S = 120.0
SIZE = (1600, 1000)
#: where the layout puts things at SIZE (px): the view area between the top bar and the time panel, the hand
#: column (2 of 5 shares), and on the right the θ grid, the h grid (2 shares each) and the bottom row (1.5)
TOP_PX, BOTTOM_PX = 38, 852
HAND_SHARE = 2 / 5
GRID_SHARES = (2.0, 2.0, 1.5)

pytestmark = pytest.mark.browser


def _rgb(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int16)


def _colourful(png: bytes) -> float:
    """Share of strongly coloured pixels (pads, series lines) in a screenshot: the loading screen has none."""
    a = _rgb(png)
    return float(((a.max(axis=2) - a.min(axis=2)) > 80).mean())


def _warm_pixels(a: np.ndarray) -> int:
    """Saturated pixels that are not the scale's blue end (hue below 200°: cyan, green, yellow, red)."""
    flat = a.reshape(-1, 3) / 255.0
    sat = flat.max(axis=1) - flat.min(axis=1)
    keep = flat[sat > 0.35]
    return sum(1 for r, g, b in keep if colorsys.rgb_to_hsv(r, g, b)[0] * 360 < 200)


def _panel(a: np.ndarray, grid: int, index: int) -> np.ndarray:
    """Pixels of finger panel `index` (FINGERS order) in grid 0 (θ) or 1 (h), 8 % margins cut."""
    x0 = int(SIZE[0] * HAND_SHARE)
    height = BOTTOM_PX - TOP_PX
    y_grid = TOP_PX + height * sum(GRID_SHARES[:grid]) / sum(GRID_SHARES)
    h_grid = height * GRID_SHARES[grid] / sum(GRID_SHARES)
    row, col = divmod(index, FINGER_COLUMNS)
    w, h = (SIZE[0] - x0) / FINGER_COLUMNS, h_grid / 2
    left, top = x0 + col * w, y_grid + row * h
    return a[int(top + 0.08 * h):int(top + 0.92 * h), int(left + 0.08 * w):int(left + 0.92 * w)]


def _series_seen(panel: np.ndarray, finger: str, min_px: int = 60) -> int:
    """How many of the finger's measured node colours cover at least min_px pixels (lines, not legend dots)."""
    n = 0
    for rgba in node_colors(FINGERS[finger]):
        close = (np.abs(panel - np.array(rgba[:3], np.int16)) <= 12).all(axis=2)
        n += int(close.sum() >= min_px)
    return n


def _settle(page, shot: Path, unlike: bytes | None = None) -> bytes:
    """The first screenshot equal to the one before it (and different from `unlike`: a new blueprint shown)."""
    last, t_end = None, time.monotonic() + STABLE_TIMEOUT_S
    old = None if unlike is None else hashlib.sha256(unlike).hexdigest()
    while time.monotonic() < t_end:
        page.wait_for_timeout(2000)  # a poll interval, not a guess: the loop ends on a stable frame
        png = page.screenshot(path=str(shot))
        digest = hashlib.sha256(png).hexdigest()
        if digest == last and digest != old and _colourful(png) > 0.002:
            return png
        last = digest
    pytest.fail(f"the web viewer did not settle within {STABLE_TIMEOUT_S:.0f} s (last: {shot})")


def test_web_viewer_shows_hand_forces_and_series(tmp_path: Path) -> None:
    if not CHROMIUM.exists():
        pytest.skip("Debian chromium is not installed (/usr/bin/chromium): apt-get install chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="the playwright Python package is not installed")
    pytest.importorskip("PIL", reason="Pillow is not installed (reads the screenshot)")
    out = Path(os.environ.get("GLH_SCREENS", tmp_path))
    mcap = tmp_path / "demo.mcap"
    write_session(mcap, duration_s=12.0)
    samples = [codec.decode(d, k) for k, _l, _p, d in Recording(mcap).raw_messages("glh/demo/glove/sample")]
    grasp = int(np.argmax([s.force_n.sum() for s in samples]))
    at_s = (samples[grasp].t_capture_ns - samples[0].t_capture_ns) / 1e9  # time_s: from the first sample
    assert samples[0].force_n.max() < 0.5 < samples[grasp].force_n.max()
    grpc_port, web_port = free_port(), free_port()
    with web_server("127.0.0.1", grpc_port, web_port) as (grpc, url):
        rec = rr.RecordingStream(APPLICATION_ID)
        rec.set_sinks(rr.GrpcSink(grpc))
        conv = convert(Recording(mcap), rec)
        rigs, present = sorted(conv.stats.rigs), conv.stats.entities
        rec.send_blueprint(blueprint(rigs, present, hand_at_s=0.0))
        rec.flush()
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS, headless=True)
            try:
                page = browser.new_page(viewport={"width": SIZE[0], "height": SIZE[1]})
                page.goto(url, wait_until="load", timeout=60_000)
                first_png = _settle(page, out / "viewer-first-frame.png")
                rec.send_blueprint(blueprint(rigs, present, hand_at_s=at_s))
                rec.flush()
                first, held = _rgb(first_png), _rgb(_settle(page, out / "viewer-grasp.png", unlike=first_png))
            finally:
                browser.close()
        rec.disconnect()
    print(f"screenshots: {out / 'viewer-first-frame.png'} {out / 'viewer-grasp.png'} (grasp at {at_s:.2f} s)")
    hand = slice(TOP_PX, int(TOP_PX + 0.7 * (BOTTOM_PX - TOP_PX))), slice(0, int(SIZE[0] * HAND_SHARE))
    warm_first, warm_held = _warm_pixels(first[hand]), _warm_pixels(held[hand])
    assert warm_held > warm_first + 400, f"pads did not change colour with force ({warm_first} -> {warm_held} px)"
    for grid in (0, 1):
        for index, finger in enumerate(FINGERS):
            if finger == "palm":
                continue
            seen = _series_seen(_panel(held, grid, index), finger)
            assert seen >= 3, f"{finger} {'θh'[grid]} panel: {seen} of its node series drawn"
