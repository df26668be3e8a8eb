"""Open a page in headless Chromium (Debian's chromium and chromium-driver) through Selenium.

:func:`open_page` starts Chromium with the flags a root user on a build machine needs (no
sandbox, no GPU, no network services, a fresh profile), loads a file and waits until every
animation box of a cmpc report has settled; :class:`Page` reads the DOM, the browser console and
screenshots of elements. :func:`skip_reason` says why the browser tests cannot run here.
"""

from __future__ import annotations

import base64
import io
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-dev-shm-usage", "--autoplay-policy=no-user-gesture-required", "--window-size=1280,1000",
    "--hide-scrollbars", "--mute-audio",
)
CHROMIUM = ("chromium", "chromium-browser")


def chromium_path() -> str | None:
    for name in CHROMIUM:
        found = shutil.which(name)
        if found:
            return found
    return None


def skip_reason() -> str | None:
    """Why a browser test cannot run here, or None when it can."""
    try:
        import selenium  # noqa: F401
    except ImportError:
        return "selenium is not installed (it is in the test extra: pip install -e '.[test]')"
    if chromium_path() is None:
        return "chromium is not installed (Debian: apt-get install chromium chromium-driver)"
    if shutil.which("chromedriver") is None:
        return "chromedriver is not installed (Debian: apt-get install chromium-driver)"
    return None


class Page:
    """A loaded page: the DOM through JavaScript, the console log, element screenshots."""

    def __init__(self, driver):
        self.driver = driver

    def js(self, script: str, *args):
        return self.driver.execute_script(script, *args)

    def console(self) -> list[dict]:
        """The browser console entries so far (level, message, source)."""
        return self.driver.get_log("browser")

    def box(self, element) -> tuple[int, int, int, int]:
        """``(x, y, width, height)`` of an element on the page [CSS pixels]."""
        r = self.js("const r = arguments[0].getBoundingClientRect();"
                    "return [r.left + window.scrollX, r.top + window.scrollY, r.width, r.height];", element)
        return tuple(int(round(v)) for v in r)

    def screenshot(self, element=None) -> np.ndarray:
        """An RGB screenshot of the whole page, or of one element, at CSS pixel scale."""
        from PIL import Image

        if element is None:
            w, h = self.js("return [document.documentElement.scrollWidth, document.documentElement.scrollHeight];")
            clip = {"x": 0, "y": 0, "width": w, "height": h, "scale": 1}
        else:
            x, y, w, h = self.box(element)
            clip = {"x": x, "y": y, "width": w, "height": h, "scale": 1}
        shot = self.driver.execute_cdp_cmd("Page.captureScreenshot", {
            "format": "png", "captureBeyondViewport": True, "fromSurface": True, "clip": clip})
        with Image.open(io.BytesIO(base64.b64decode(shot["data"]))) as im:
            return np.asarray(im.convert("RGB")).copy()


@contextmanager
def open_page(path: Path, timeout: float = 60.0):
    """Load ``path`` in headless Chromium; yield a :class:`Page` once its animations have settled.

    Settled: every ``.anim`` box of the report has ``data-state`` (``loaded`` or ``failed``),
    i.e. its loading bar is gone or says what failed.
    """
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.support.ui import WebDriverWait

    with tempfile.TemporaryDirectory(prefix="cmpc-chromium-") as profile:
        options = webdriver.ChromeOptions()
        options.binary_location = chromium_path()
        for flag in CHROMIUM_FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--user-data-dir={profile}")
        options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
        try:
            driver.set_page_load_timeout(timeout)
            driver.get(Path(path).resolve().as_uri())
            WebDriverWait(driver, timeout).until(lambda d: d.execute_script(
                "return document.readyState === 'complete' && "
                "Array.from(document.querySelectorAll('.anim')).every(b => b.dataset.state);"))
            yield Page(driver)
        finally:
            driver.quit()


def crop(rgb: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """The part of a page screenshot inside ``box`` = ``(x, y, width, height)``."""
    x, y, w, h = box
    return rgb[y:y + h, x:x + w]


def is_blank(rgb: np.ndarray) -> bool:
    """Nearly one flat colour (an empty region of the screenshot)."""
    if rgb.size == 0:
        return True
    packed = rgb.reshape(-1, 3).astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], dtype=np.uint32)
    return float(rgb.std()) < 8.0 or np.unique(packed).size < 8
