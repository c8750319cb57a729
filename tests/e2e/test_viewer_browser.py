# test_viewer_browser.py: the orbit viewer in headless Chromium (Playwright driving /usr/bin/chromium; never
# `playwright install`) against the real service: drag on the canvas, the image changes, the overlay shows fps;
# the transfer-function editor, the blend selector, the screenshot, the URL state and the keyboard.
# Saves results/viewer.png.
from __future__ import annotations

import json
import re
import time
from pathlib import Path

import httpx
import pytest
from PIL import Image

from tests.conftest import REPO
from tests.e2e.conftest import start_service, stop_service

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


TOKEN = "viewer-test-token-1234"


@pytest.fixture(scope="module")
def token_service(tmp_path_factory):
    svc = start_service(tmp_path_factory.mktemp("e2e-token"), SHEARWATER_API_TOKEN=TOKEN)
    yield svc
    stop_service(svc)


def canvas_pixels(page) -> str:
    return page.evaluate("document.getElementById('view').toDataURL('image/png')")


def wait_still(page, timeout: float = 30000) -> None:
    """Until the canvas shows the still frame of the latest update the page sent; an error the viewer shows
    instead fails at once, with its message."""
    page.wait_for_function("(() => { const d = document.getElementById('view').dataset;"
                           " return document.getElementById('message').classList.contains('error')"
                           " || (d.quality === 'still' && d.sent !== undefined && d.shown === d.sent); })()",
                           timeout=timeout)
    message = page.locator("#message")
    assert "error" not in (message.get_attribute("class") or ""), f"the viewer shows: {message.inner_text()}"


def open_viewer(browser, url: str, init_script: str | None = None):
    """A page on `url` that has shown its first still frame; page.sent collects the view updates it sends."""
    page = browser.new_page(viewport={"width": 1100, "height": 900})
    if init_script:
        page.add_init_script(init_script)
    page.errors = []
    page.sent = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.on("websocket", lambda ws: ws.on("framesent", lambda f: page.sent.append(json.loads(f))))
    page.goto(url)
    wait_still(page)
    return page


def updates(page, since: int = 0) -> list[dict]:
    return [m for m in page.sent[since:] if m.get("type") == "view"]


def wait_for_view(page, wanted, what: str, timeout_s: float = 30.0) -> None:
    """Until the page has sent a view update for which `wanted(view)` holds, then its still frame: a key's
    update reaches page.sent a moment after the press, and wait_still alone may see the previous still frame."""
    deadline = time.monotonic() + timeout_s
    while not (sent := updates(page)) or not wanted(sent[-1]["view"]):
        assert time.monotonic() < deadline, f"no view update {what}: last {sent[-1:]}"
        page.wait_for_timeout(50)  # lets Playwright deliver the WebSocket frames the page sent
    wait_still(page)


def changes_the_image(page, action, what: str) -> list[dict]:
    """Runs `action`, waits for its still frame and checks the image changed; the view updates it sent."""
    before, mark = canvas_pixels(page), len(page.sent)
    action()
    wait_still(page)
    assert canvas_pixels(page) != before, f"the image did not change: {what}"
    return updates(page, mark)


def screenshot(page) -> tuple[str, Image.Image]:
    """Clicks the screenshot button: the downloaded file's suggested name and its image."""
    with page.expect_download(timeout=30000) as download:
        page.click("#screenshot")
    return download.value.suggested_filename, Image.open(download.value.path())


def drag(page, selector: str, start: tuple[float, float], end: tuple[float, float], steps: int = 12) -> None:
    """Drags with the mouse from `start` to `end`, in CSS pixels inside the element."""
    box = page.locator(selector).bounding_box()
    page.mouse.move(box["x"] + start[0], box["y"] + start[1])
    page.mouse.down()
    for i in range(1, steps + 1):
        t = i / steps
        page.mouse.move(box["x"] + start[0] + t * (end[0] - start[0]), box["y"] + start[1] + t * (end[1] - start[1]))
        page.wait_for_timeout(25)
    page.mouse.up()


def set_range(page, selector: str, value: float) -> None:
    """Moves a range slider as a user would end a drag on it: input, then change."""
    page.eval_on_selector(selector, "(el, v) => { el.value = v; el.dispatchEvent(new Event('input'));"
                                    " el.dispatchEvent(new Event('change')); }", value)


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


def test_dragging_an_opacity_point_sends_inline_tfs_and_changes_the_image(service, browser):
    page = open_viewer(browser, service.url)
    preset_image = canvas_pixels(page)
    points = json.loads(page.get_attribute("#tf-canvas", "data-points"))
    assert len(points) == 3, points  # ct-bone: (0.40, 0) (0.50, 0.6) (0.62, 1)
    x, y = points[1]
    sent = changes_the_image(page, lambda: drag(page, "#tf-canvas", (x, y), (x + 20, y + 45)),  # later, see-through
                             "an opacity point moved")
    moving = [m for m in sent if m["moving"]]
    assert moving and all(isinstance(m["transfer_function"], dict) for m in moving), sent
    last = sent[-1]
    assert last["moving"] is False
    tf = last["transfer_function"]
    assert tf["domain"] == "normalized" and len(tf["opacity"]) == 3
    assert tf["opacity"][1][0] > 0.5 and tf["opacity"][1][1] < 0.3, tf["opacity"]
    assert tf["opacity"][0] == [0.4, 0.0] and tf["opacity"][2] == [0.62, 1.0]  # the others did not move
    assert page.inner_text("#tf-name") == "(edited)"
    page.click("#tf-revert")
    wait_still(page)
    assert updates(page)[-1]["transfer_function"] == "ct-bone"
    assert canvas_pixels(page) == preset_image, "Revert does not give the preset's image back"
    assert not page.errors, page.errors
    page.close()


def test_blend_selector_switches_to_mip(service, browser):
    page = open_viewer(browser, service.url)
    sent = changes_the_image(page, lambda: page.select_option("#blend", "mip"), "MIP looks like composite")
    assert sent[-1]["blend"] == "mip"
    page.wait_for_function("location.search.includes('blend=mip')")
    page.close()


def test_screenshot_downloads_a_png_of_the_requested_size(service, browser):
    page = open_viewer(browser, service.url)
    page.select_option("#shot-size", "1024")
    name, img = screenshot(page)
    assert name.endswith("1024x1024.png"), name
    assert img.format == "PNG" and img.size == (1024, 1024)
    assert img.convert("L").getextrema()[1] > 0, "the screenshot is black"
    assert not page.errors, page.errors
    page.close()


def test_keyboard_arrows_rotate_and_r_resets(service, browser):
    page = open_viewer(browser, service.url)
    before = canvas_pixels(page)
    sent = changes_the_image(page, lambda: (page.keyboard.press("ArrowRight"), page.keyboard.press("ArrowDown")),
                             "arrow keys")
    view = sent[-1]["view"]
    assert (view["azimuth"], view["elevation"]) == (35, 25), view
    page.keyboard.press("+")
    wait_for_view(page, lambda v: v["zoom"] == pytest.approx(1.1), "zooming to 1.1 after +")
    page.keyboard.press("r")
    wait_for_view(page, lambda v: v == {"azimuth": 30, "elevation": 20, "roll": 0, "zoom": 1}, "back to the default after r")
    assert canvas_pixels(page) == before, "r did not restore the default view"
    page.click("#overlay-toggle")
    assert not page.is_visible("#stages") and page.get_attribute("#overlay-toggle", "aria-expanded") == "false"
    page.close()


def test_a_copied_url_restores_the_view(service, browser):
    page = open_viewer(browser, service.url)
    page.select_option("#preset", "ct-skin")
    wait_still(page)
    points = json.loads(page.get_attribute("#tf-canvas", "data-points"))
    x, y = points[0]
    drag(page, "#tf-canvas", (x, y), (x - 10, y))  # ct-skin's ramp starts earlier
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("-")
    page.select_option("#blend", "mip")
    page.click("#crop-box summary")
    set_range(page, "#crop-max-0", 0.7)
    page.check("#clip-on")
    set_range(page, "#clip-offset", 20)
    page.select_option("#size", "384")
    wait_still(page)
    page.wait_for_function("location.search.includes('size=384') && location.search.includes('clip=')")
    page.wait_for_timeout(400)  # the URL follows the last change within 250 ms
    link = page.url
    last = updates(page)[-1]
    assert isinstance(last["transfer_function"], dict) and last["blend"] == "mip"
    assert last["crop"] == {"min": [0, 0, 0], "max": [0.7, 1, 1]} and last["clip_planes"][0]["offset"] == 20
    shown = canvas_pixels(page)
    page.close()

    again = open_viewer(browser, link)
    restored = updates(again)[-1]
    for key in ("dataset", "transfer_function", "view", "blend", "crop", "clip_planes", "method", "compositing",
                "width", "height"):
        assert restored[key] == last[key], key
    assert again.input_value("#preset") == "ct-skin" and again.input_value("#blend") == "mip"
    assert again.input_value("#crop-max-0") == "0.7" and again.is_checked("#clip-on")
    assert canvas_pixels(again) == shown, "the link shows another image"
    assert not again.errors, again.errors
    again.close()


def test_the_editors_preset_copies_render_as_the_pools_presets(service):
    """web/presets.json mirrors the pool's presets: each renders the same pixels by name and inline."""
    tfs = {k: v for k, v in json.loads((REPO / "web" / "presets.json").read_text()).items() if not k.startswith("_")}
    names = httpx.get(service.url + "presets", timeout=10).json()["presets"]
    assert sorted(tfs) == sorted(p["name"] for p in names)
    with service.http() as http:
        for name, tf in tfs.items():
            body = {"dataset": "cthead", "width": 96, "height": 96, "format": "raw", "view": {"azimuth": 40, "elevation": 15}}
            by_name = http.post("render", json={**body, "transfer_function": name})
            inline = http.post("render", json={**body, "transfer_function": tf})
            assert by_name.status_code == inline.status_code == 200, (by_name.text, inline.text)
            assert by_name.content == inline.content, f"web/presets.json differs from the pool's {name}"


def test_the_viewer_works_with_the_api_token(token_service, browser):
    assert httpx.get(token_service.url + "datasets/cthead/histogram", timeout=10).status_code == 401
    page = open_viewer(browser, token_service.url + "#token=" + TOKEN)
    assert "token" not in page.url  # the fragment is dropped once the cookie holds the token
    page.wait_for_function("document.getElementById('tf-canvas').dataset.bins === '256'", timeout=10000)
    assert screenshot(page)[1].size == (512, 512)
    x, y = json.loads(page.get_attribute("#tf-canvas", "data-points"))[1]
    changes_the_image(page, lambda: drag(page, "#tf-canvas", (x, y), (x, y + 40)), "an opacity point moved")
    assert not page.errors, page.errors
    page.close()


def canvas_rgb(page):
    """The canvas as an array of rows of RGB pixels (numpy), read through getImageData."""
    import numpy as np
    data = page.evaluate("(() => { const c = document.getElementById('view');"
                         " return Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data); })()")
    side = int(page.get_attribute("#view", "width"))
    return np.array(data, np.uint8).reshape(side, side, 4)[..., :3]


def test_crop_slider_and_clip_plane_cut_the_image_where_they_say(service, browser):
    """Looking along z (az 0, el 0): the x crop slider at 0.5 empties one half of the image and leaves the other
    as it was away from the cut; the clip plane with its default normal (+x) and offset 0 removes the same voxels."""
    page = open_viewer(browser, service.url + "?dataset=cthead&tf=ct-bone&az=0&el=0&size=256")
    whole = canvas_rgb(page)
    assert whole[..., 0].sum() > 0
    page.click("#crop-box summary")
    sent = changes_the_image(page, lambda: set_range(page, "#crop-max-0", 0.5), "the crop slider")
    assert sent[-1]["crop"] == {"min": [0, 0, 0], "max": [0.5, 1, 1]}, sent[-1]
    cropped = canvas_rgb(page)
    lit = cropped.any(axis=(0, 2)).nonzero()[0]
    n = cropped.shape[1]
    kept_right = lit.mean() > n / 2
    gone = slice(0, n // 2 - 2) if kept_right else slice(n // 2 + 2, n)
    kept = slice(n // 2 + 2, n) if kept_right else slice(0, n // 2 - 2)
    assert whole[:, gone].any() and not cropped[:, gone].any(), "the cropped half must be empty"
    assert (cropped[:, kept] == whole[:, kept]).all(), "the kept half must equal the uncropped image"
    set_range(page, "#crop-max-0", 1)
    wait_still(page)
    assert (canvas_rgb(page) == whole).all(), "the full crop box gives the whole image back"
    sent = changes_the_image(page, lambda: page.check("#clip-on"), "the clip plane")
    plane = sent[-1]["clip_planes"]
    assert len(plane) == 1 and plane[0]["offset"] == 0 and plane[0]["normal"][0] == 1, plane
    assert (canvas_rgb(page) == cropped).all(), "the plane x > centre removes what the crop to x < 0.5 removes"
    assert not page.errors, page.errors
    page.close()


def test_a_colour_stop_added_on_the_bar_and_recoloured_changes_the_image(service, browser):
    page = open_viewer(browser, service.url)
    before = json.loads(json.dumps(updates(page)[-1]))
    box = page.locator("#tf-canvas").bounding_box()
    x, y = box["width"] * 0.55, box["height"] - 6 - 7  # the middle of the colour bar (PAD 6, BAR_H 14)
    page.mouse.click(box["x"] + x, box["y"] + y)
    assert page.is_enabled("#tf-color"), "a click on the bar selects the new stop"

    def recolour():
        page.eval_on_selector("#tf-color", "el => { el.value = '#ff0000'; el.dispatchEvent(new Event('input'));"
                                           " el.dispatchEvent(new Event('change')); }")

    sent = changes_the_image(page, recolour, "a colour stop turned red")
    tf = sent[-1]["transfer_function"]
    assert isinstance(tf, dict) and sent[-1]["moving"] is False
    old = before["transfer_function"]
    old_stops = len(old["color"]) if isinstance(old, dict) else 2  # ct-bone: two colour stops
    assert len(tf["color"]) == old_stops + 1, tf["color"]
    red = [p for p in tf["color"] if p[1:] == [1, 0, 0]]
    assert len(red) == 1 and 0.5 < red[0][0] < 0.6, tf["color"]
    assert tf["opacity"] == [[0.4, 0.0], [0.5, 0.6], [0.62, 1.0]], "the opacity points did not move"
    assert not page.errors, page.errors
    page.close()


def test_the_screenshot_is_the_render_of_the_view_shown(service, browser):
    """After switching to MIP and cropping, the downloaded PNG equals POST /render of the fields the page sent."""
    import io

    import numpy as np
    page = open_viewer(browser, service.url + "?dataset=cthead&tf=ct-bone&az=50&el=10&size=256&blend=mip"
                                              "&crop=0,0,0,0.7,1,1")
    last = updates(page)[-1]
    assert last["blend"] == "mip" and last["crop"]["max"] == [0.7, 1, 1], last
    page.select_option("#shot-size", "view")
    _, shot = screenshot(page)
    assert shot.size == (256, 256)
    fields = {k: last[k] for k in ("dataset", "transfer_function", "method", "compositing", "view", "blend", "crop")}
    with service.http() as http:
        r = http.post("/render", json={**fields, "width": 256, "height": 256, "format": "png"})
        plain = http.post("/render", json={**fields, "blend": "composite", "width": 256, "height": 256, "format": "png"})
    assert r.status_code == 200 and plain.status_code == 200, r.text
    want = np.asarray(Image.open(io.BytesIO(r.content)).convert("RGBA"))
    got = np.asarray(shot.convert("RGBA"))
    assert np.array_equal(got, want), "the screenshot is another image than the view's render"
    assert not np.array_equal(got, np.asarray(Image.open(io.BytesIO(plain.content)).convert("RGBA")))
    page.close()


# The browser's image decodes finish in any order; this makes it so every time: a JPEG (the interactive
# frames) decodes 400 ms late, anything else (the still PNG) at once.
LATE_JPEG_DECODES = """
(() => {
  const decode = window.createImageBitmap.bind(window);
  window.createImageBitmap = (blob, ...rest) => blob.type === "image/jpeg"
    ? new Promise((ok, fail) => setTimeout(() => decode(blob, ...rest).then(ok, fail), 400))
    : decode(blob, ...rest);
})();
"""


def test_a_frame_decoded_late_never_replaces_the_still_frame_after_it(service, browser):
    page = open_viewer(browser, service.url, init_script=LATE_JPEG_DECODES)
    still = canvas_pixels(page)
    box = page.locator("#view").bounding_box()
    drag(page, "#view", (box["width"] / 2, box["height"] / 2), (box["width"] / 2 + 120, box["height"] / 2 + 20))
    wait_still(page)
    assert page.get_attribute("#view", "data-quality") == "still"
    moved = canvas_pixels(page)
    page.wait_for_timeout(1200)  # every late interactive decode has finished by now
    assert page.get_attribute("#view", "data-quality") == "still", "an older interactive frame replaced the still one"
    assert page.get_attribute("#view", "data-shown") == page.get_attribute("#view", "data-sent")
    assert canvas_pixels(page) == moved != still
    assert not page.errors, page.errors
    page.close()


def test_a_viewer_over_the_limit_says_why_and_comes_in_when_a_place_frees(tmp_path, browser):
    svc = start_service(tmp_path, SHEARWATER_WS_MAX_CLIENTS=1)
    try:
        first = open_viewer(browser, svc.url)
        second = browser.new_page(viewport={"width": 1100, "height": 900})
        second.goto(svc.url)
        second.wait_for_function("document.getElementById('message').textContent.includes('too many viewers')",
                                 timeout=10000)
        assert second.locator("#message").inner_text() == (
            "too many viewers: ws_max_clients is 1; try again later; retrying in 5 s")
        first.close()                                        # its place frees: the second comes in on its retry
        second.wait_for_function("!document.getElementById('message').classList.contains('error')", timeout=15000)
        wait_still(second, timeout=20000)
        second.close()
    finally:
        stop_service(svc)
