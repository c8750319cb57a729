# test_viewer_browser.py: the orbit viewer in headless Chromium (Playwright driving /usr/bin/chromium; never
# `playwright install`) against the real service: drag on the canvas, the image changes, the overlay shows fps.
# Saves results/viewer.png.
from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = [pytest.mark.e2e, pytest.mark.browser]

CHROMIUM = Path("/usr/bin/chromium")
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.fail("/usr/bin/chromium is missing: bash scripts/setup.sh --with-browser installs it")
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def canvas_pixels(page) -> str:
    return page.evaluate("document.getElementById('view').toDataURL('image/png')")


def test_drag_rotates_the_view_and_the_overlay_shows_fps(service, browser):
    page = browser.new_page(viewport={"width": 1100, "height": 760})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(service.url)
    page.wait_for_function("Number(document.getElementById('view').dataset.frames || 0) >= 1", timeout=30000)
    page.wait_for_function("document.getElementById('view').dataset.quality === 'still'", timeout=30000)
    before = canvas_pixels(page)
    frames_before = int(page.get_attribute("#view", "data-frames"))

    box = page.locator("#view").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    for i in range(1, 21):
        page.mouse.move(cx + 8 * i, cy + 2 * i)
        page.wait_for_timeout(30)
    page.mouse.up()

    page.wait_for_function(f"Number(document.getElementById('view').dataset.frames) > {frames_before + 1}", timeout=30000)
    page.wait_for_function("document.getElementById('view').dataset.quality === 'still'", timeout=30000)
    page.wait_for_timeout(300)
    after = canvas_pixels(page)
    assert after != before, "the image did not change after the drag"
    fps = page.inner_text("#fps")
    assert re.fullmatch(r"\d+(\.\d+)? fps", fps), fps
    assert float(fps.split()[0]) > 0
    assert re.search(r"latency \d", page.inner_text("#latency"))
    stages = page.inner_text("#stages")
    for stage in ("render", "warp", "composite", "total"):
        assert stage in stages
    assert "ranks" in page.inner_text("#partition")
    assert not errors, errors
    (REPO / "results").mkdir(exist_ok=True)
    page.screenshot(path=str(REPO / "results" / "viewer.png"))
    page.close()


def test_selectors_are_filled_and_the_results_page_loads(service, browser):
    page = browser.new_page()
    page.goto(service.url)
    page.wait_for_function("document.getElementById('dataset').options.length > 0", timeout=30000)
    assert "cthead" in page.inner_text("#dataset")
    assert "ct-bone" in page.inner_text("#preset")
    assert "2d-balanced" in page.inner_text("#method")
    page.wait_for_function("document.getElementById('ranks').options.length > 0", timeout=30000)
    page.goto(service.url + "results.html")
    page.wait_for_load_state("load")
    if (REPO / "results" / "error_vs_time.png").exists():
        assert page.is_visible("#plot")
    else:
        page.wait_for_selector("#missing", state="visible", timeout=5000)
    page.close()
