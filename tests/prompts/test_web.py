"""The drawing page in a real headless browser (Debian chromium + chromedriver, selenium)."""

import base64
import json
import shutil
import tempfile

import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import geometry
from crayon_jax.prompts import draw
from crayon_jax.prompts.web import server

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")


def _view():
    # A textured plane facing the camera at 5 m: analytic depth, no GL needed.
    cam = geometry.make_camera(jnp.array(5.0), jnp.array(0.2), jnp.array(0.6))
    rng = np.random.default_rng(0)
    rgb = (rng.integers(90, 160, (336, 336, 1)) + np.array([10, 0, -10])).astype(np.uint8)
    K = np.asarray(cam.K)
    R, t = np.asarray(cam.world_from_cam)[:3, :3], np.asarray(cam.world_from_cam)[:3, 3]
    n_c = R.T @ (-R[:, 2])  # plane normal facing the camera
    p_c = R.T @ (np.zeros(3) - t)
    rr, cc = np.mgrid[:336, :336] + 0.5
    rays = np.stack([(cc - K[0, 2]) / K[0, 0], (rr - K[1, 2]) / K[1, 1], np.ones_like(rr)], -1)
    depth = ((n_c @ p_c) / (rays @ n_c)).astype(np.float32)
    return server.View(rgb, depth, cam)


def test_predict_endpoint_without_browser():
    view = _view()
    from crayon_jax.types import Prompt

    p = Prompt(contact_px=np.array([150.5, 160.5]), up_px=np.array([-10.0, 6.0]),
               forward_px=np.array([5.0, 11.0]), move_px=np.array([8.0, -6.0]),
               valid=np.ones(4, bool))
    img = draw.draw_prompt(view.rgb, p, "d")
    url = "data:image/png;base64," + base64.b64encode(server._png_bytes(img)).decode()
    out = server.predict({"v": view}, {"render": "v", "image": url})
    assert out["prompt"]["valid"] == [True, True, True, True]
    assert np.linalg.norm(np.array(out["prompt"]["contact_px"]) - [150.5, 160.5]) < 0.75
    # the lifted pose re-projects onto the drawn contact
    assert np.linalg.norm(np.array(out["reprojected"]["contact_px"]) - [150.5, 160.5]) < 0.75
    assert out["redrawn_png"].startswith("data:image/png;base64,")


@pytest.mark.skipif(not (CHROMIUM and DRIVER),
                    reason="needs Debian chromium + chromedriver (apt-get install chromium "
                           "chromium-driver; .ci/setup does it as root)")
def test_draw_in_headless_chromium():
    webdriver = pytest.importorskip("selenium.webdriver", reason="needs selenium (dev extra)")
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    srv = server.make_server({"plane": _view()})
    server.serve_in_thread(srv)
    url = f"http://127.0.0.1:{srv.server_address[1]}/"
    profile = tempfile.mkdtemp(prefix="chromium-test-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              f"--user-data-dir={profile}", "--window-size=1600,1000",
              "--force-device-scale-factor=1"):
        opts.add_argument(a)
    drv = webdriver.Chrome(service=webdriver.ChromeService(executable_path=DRIVER),
                           options=opts)
    try:
        drv.get(url)
        WebDriverWait(drv, 20).until(
            lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-loaded"))
        canvas = drv.find_element(By.ID, "draw")
        # The canvas is 336 px shown at 672 CSS px: image (row, col) = CSS offset / 2.
        w = canvas.size["width"]
        scale = w / 336.0

        def at(row, col):  # offset from the element centre, in CSS px
            return (col * scale - w / 2, row * scale - canvas.size["height"] / 2)

        def tool(name):
            drv.find_element(By.CSS_SELECTOR, f'button[data-tool="{name}"]').click()

        tool("contact")
        ActionChains(drv).move_to_element_with_offset(canvas, *at(150.5, 170.5)).click().perform()
        strokes = {"up": (138.5, 178.5), "forward": (156.5, 181.5), "move": (155.5, 162.5)}
        for name, end in strokes.items():
            tool(name)
            (ActionChains(drv).move_to_element_with_offset(canvas, *at(150.5, 170.5))
             .click_and_hold().move_to_element_with_offset(canvas, *at(*end))
             .release().perform())
        drv.find_element(By.ID, "extract").click()
        WebDriverWait(drv, 30).until(
            lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-result"))
        out = json.loads(drv.find_element(By.TAG_NAME, "body").get_attribute("data-result"))
        assert "error" not in out, out.get("error")
        assert out["prompt"]["valid"] == [True, True, True, True]
        assert out["report"]["level"] == "d"
        contact = np.array(out["prompt"]["contact_px"])
        assert np.linalg.norm(contact - [150.5, 170.5]) <= 1.5  # mouse positions are whole CSS px
        for name, end in strokes.items():
            want = np.array(end) - [150.5, 170.5]
            got = np.array(out["prompt"][f"{name}_px"])
            cos = want @ got / np.linalg.norm(want) / np.linalg.norm(got)
            assert np.degrees(np.arccos(min(cos, 1.0))) < 8.0, name
        assert drv.find_element(By.ID, "result").get_attribute("src").startswith("data:image/png")
        # clearing and extracting gives a clear error on the page, not a guess
        drv.find_element(By.ID, "clear").click()
        drv.execute_script("document.body.dataset.result = ''")
        drv.find_element(By.ID, "extract").click()
        WebDriverWait(drv, 30).until(
            lambda d: d.find_element(By.TAG_NAME, "body").get_attribute("data-result"))
        assert "no blue contact dot" in drv.find_element(By.ID, "error").text
    finally:
        drv.quit()
        srv.shutdown()
        srv.server_close()
        shutil.rmtree(profile, ignore_errors=True)
