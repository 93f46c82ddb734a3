"""Helpers of the web editor's browser tests (tests/ui/test_ui_browser*.py): Debian's chromium and
chromium-driver through selenium, headless, WebGL on SwiftShader; ``gaussedit ui`` started in a subprocess; the
page's fields by label; screenshots and their pixel statistics.

The fixture ``browser_tools`` skips, with the reason, where selenium, viser, chromium or chromedriver is missing
(``.ci/run`` installs chromium and chromium-driver). Every wait has a timeout and each test a deadline
(:class:`Deadline`), so none can hang. Screenshots are kept in ``test-artifacts/ui/`` at the repository root.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ui_helpers import TINY

REPO_ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO_ROOT / "test-artifacts" / "ui"
DEADLINE_S = 300  # each test, hard (they take 30-90 s on 2 cores, longer while other jobs load them)
WAIT_S = 60  # one step of it
RUN_WAIT_S = 180  # the edit run
ITERATIONS = 12
CHROME_FLAGS = (
    "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-dev-shm-usage", "--window-size=1400,1000", "--disable-gpu-sandbox", "--no-first-run",
)  # fmt: skip

def _find(*names: str) -> str | None:
    for name in names:
        found = shutil.which(name)
        if found:
            return found
    return None


@pytest.fixture(scope="module")
def browser_tools():
    """(chromium, chromedriver) paths; skips with the reason when anything the test needs is missing."""
    pytest.importorskip("selenium", reason="selenium is not installed (pip install gaussedit[test])")
    pytest.importorskip("viser", reason="viser is not installed (pip install gaussedit[ui])")
    chromium = _find("chromium", "chromium-browser", "google-chrome")
    driver = _find("chromedriver")
    if chromium is None or driver is None:
        pytest.skip("chromium and chromedriver are not installed (apt-get install chromium chromium-driver)")
    return chromium, driver


class Deadline:
    """SIGALRM after ``seconds``: raises TimeoutError in the test, so cleanup still runs."""

    def __init__(self, seconds: int) -> None:
        self.seconds = seconds

    def _fire(self, signum, frame):
        raise TimeoutError(f"the browser test ran past its {self.seconds} s deadline")

    def __enter__(self):
        self._armed = threading.current_thread() is threading.main_thread()  # signals need the main thread
        if self._armed:
            self._old = signal.signal(signal.SIGALRM, self._fire)
            signal.alarm(self.seconds)
        return self

    def __exit__(self, *exc):
        if self._armed:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, self._old)


def _start_ui(tmp_path: Path, *args: str, tiny: bool = True) -> tuple[subprocess.Popen, str]:
    sets = [arg for item in TINY for arg in ("--set", item)] if tiny else []
    with open(tmp_path / "ui.log", "wb") as log:  # the child keeps its own descriptor
        proc = _popen_ui(tmp_path, [*sets, *args], log)
    ready, _, _ = select.select([proc.stdout], [], [], WAIT_S)
    url = proc.stdout.readline().strip() if ready else ""
    if not re.fullmatch(r"http://127\.0\.0\.1:\d+", url):
        proc.kill()
        raise AssertionError(f"gaussedit ui printed {url!r}; log: {(tmp_path / 'ui.log').read_text()[-2000:]}")
    return proc, url


def _popen_ui(tmp_path: Path, sets: list[str], log) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gaussedit", "ui", "--port", "0", "--workspace", str(tmp_path / "ws"),
         "--iterations", str(ITERATIONS), "--preview-every", "4", "--seed", "0", *sets],  # later flags win
        stdout=subprocess.PIPE, stderr=log, text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"},  # one torch thread per run
    )  # fmt: skip


def _stop_ui(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Page:
    """The editor's page: its fields by label, screenshots, pixel statistics."""

    def __init__(self, driver, artifacts: Path) -> None:
        from selenium.webdriver.support.ui import WebDriverWait

        self.driver, self.artifacts = driver, artifacts
        self.wait = WebDriverWait(driver, WAIT_S, poll_frequency=0.2)

    def field(self, label: str):
        """The input of the GUI element labelled ``label``."""
        from selenium.webdriver.common.by import By

        # viser lays a row out as [label] [control]; the label's "for" is not always the input's id
        row = f"//label[normalize-space()='{label}']/ancestor::div[1]/following-sibling::*"
        return self.driver.find_element(By.XPATH, f"({row}//*[self::input[not(@type='hidden')] or self::textarea])[1]")

    def value(self, label: str) -> str:
        from selenium.common.exceptions import WebDriverException

        try:
            return self.field(label).get_attribute("value") or ""
        except WebDriverException:  # not rendered yet, or re-rendered while read
            return ""

    def until_value(self, label: str, predicate, what: str) -> str:
        self.wait.until(lambda _: predicate(self.value(label)), f"{label!r} never {what}; last {self.value(label)!r}")
        return self.value(label)

    def type_into(self, label: str, text: str) -> None:
        from selenium.webdriver.common.keys import Keys

        element = self.field(label)
        element.click()
        element.send_keys(Keys.CONTROL, "a")
        element.send_keys(Keys.DELETE)
        element.send_keys(text)
        element.send_keys(Keys.TAB)

    def type_keys(self, label: str, text: str) -> None:
        """Clear the field, then type ``text`` one key at a time, as a person does, and leave the field."""
        from selenium.webdriver.common.keys import Keys

        element = self.field(label)
        element.click()
        element.send_keys(Keys.CONTROL, "a")
        element.send_keys(Keys.DELETE)
        for key in text:
            element.send_keys(key)
            time.sleep(0.05)
        element.send_keys(Keys.TAB)

    def shown(self, text: str):
        """The innermost element whose text holds ``text`` (waits for it); its (top, bottom) on the screen too."""
        from selenium.webdriver.common.by import By

        xpath = f"//*[contains(normalize-space(.), {xpath_literal(text)}) and not(*[contains(normalize-space(.), " \
                f"{xpath_literal(text)})])]"
        element = self.wait.until(lambda d: next(iter(d.find_elements(By.XPATH, xpath)), None), f"{text!r} never shown")
        top, bottom, height = self.driver.execute_script(
            "const r = arguments[0].getBoundingClientRect(); return [r.top, r.bottom, window.innerHeight];", element)
        return element, (top, bottom, height)

    def click(self, text: str) -> None:
        from selenium.webdriver.common.by import By

        button = self.driver.find_element(By.XPATH, f"//button[normalize-space()='{text}']")
        self.wait.until(lambda _: button.is_enabled(), f"button {text!r} stayed disabled")
        self.driver.execute_script("arguments[0].scrollIntoView({block: 'center'});", button)  # as a person scrolls
        button.click()

    def viewport(self, name: str | None = None) -> np.ndarray:
        """A screenshot's 3D view (left of the control panel, below the notification corner) as (H, W, 3)
        uint8; saved as ``name``.png when given."""
        from PIL import Image

        png = self.driver.get_screenshot_as_png()
        if name:
            (self.artifacts / f"{name}.png").write_bytes(png)
        image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        h, w = image.shape[:2]
        return image[int(0.2 * h) : int(0.95 * h), int(0.25 * w) : int(0.68 * w)]


@contextlib.contextmanager
def open_editor(browser_tools, tmp_path: Path, *args: str, tiny: bool = True):
    """``gaussedit ui`` started with ``args`` (and the tiny mock settings unless ``tiny`` is false) and its page
    open in chromium: yields the :class:`Page`; the last screenshot is kept as ``99-last-<test>.png``, the browser
    and the server are stopped however the test ends."""
    from selenium import webdriver
    from selenium.common.exceptions import WebDriverException
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    chromium, chromedriver = browser_tools
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    proc, url = _start_ui(tmp_path, *args, tiny=tiny)
    driver = None
    try:
        options = Options()
        options.binary_location = chromium
        for flag in CHROME_FLAGS:
            options.add_argument(flag)
        driver = webdriver.Chrome(options=options, service=Service(chromedriver))
        driver.set_page_load_timeout(WAIT_S)
        driver.set_script_timeout(WAIT_S)
        driver.get(url)
        page = Page(driver, ARTIFACTS)
        page.proc = proc
        yield page
    finally:
        if driver is not None:
            with contextlib.suppress(WebDriverException):
                driver.save_screenshot(str(ARTIFACTS / f"99-last-{tmp_path.name}.png"))
            driver.quit()
        _stop_ui(proc)


def xpath_literal(text: str) -> str:
    return f"'{text}'" if "'" not in text else "concat('" + "', \"'\", '".join(text.split("'")) + "')"


def not_blank(view: np.ndarray) -> tuple[float, float]:
    """(standard deviation of the grey levels, fraction of pixels far from the background colour: the median of
    the view's top rows, which show the sky behind the scene)."""
    grey = view.astype(np.float64).mean(axis=2)
    background = np.median(view[:6].reshape(-1, 3), axis=0).astype(np.int16)
    differs = (np.abs(view.astype(np.int16) - background).max(axis=2) > 24).mean()
    return float(grey.std()), float(differs)


def mismatch(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels whose colour differs by more than 40 levels in some channel."""
    return float((np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2) > 40).mean())


def driver_screenshot(driver, path: Path | None = None) -> np.ndarray:
    """The whole page as (H, W, 3) uint8 (saved to ``path`` when given)."""
    from PIL import Image

    png = driver.get_screenshot_as_png()
    if path is not None:
        path.write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
