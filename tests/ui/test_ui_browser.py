"""The web editor in a real browser: Debian's chromium and chromium-driver through selenium, headless, WebGL on
SwiftShader.

It starts ``gaussedit ui`` (the demo scene, a tiny mock pipeline), opens the page, checks that the canvas is not
blank (pixel statistics of a screenshot), moves the ROI through its "Center X" field and sees the count of
Gaussians inside change, runs a short edit and waits for the progress to reach the end and the preview to become
the final scene (the "Preview" field, and a screenshot that differs from the one before the run). Screenshots are
kept in ``test-artifacts/ui/`` at the repository root (the path is printed).

Skipped, with the reason, where selenium, viser, chromium or chromedriver is missing (``.ci/run`` installs
chromium and chromium-driver). Every wait has a timeout and the whole test has a deadline, so it cannot hang.
"""

from __future__ import annotations

import contextlib
import io
import json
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

pytestmark = pytest.mark.slow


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


class _Deadline:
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

        xpath = f"//*[contains(normalize-space(.), {_xpath_literal(text)}) and not(*[contains(normalize-space(.), " \
                f"{_xpath_literal(text)})])]"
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


def _xpath_literal(text: str) -> str:
    return f"'{text}'" if "'" not in text else "concat('" + "', \"'\", '".join(text.split("'")) + "')"


def _not_blank(view: np.ndarray) -> tuple[float, float]:
    """(standard deviation of the grey levels, fraction of pixels far from the background colour: the median of
    the view's top rows, which show the sky behind the scene)."""
    grey = view.astype(np.float64).mean(axis=2)
    background = np.median(view[:6].reshape(-1, 3), axis=0).astype(np.int16)
    differs = (np.abs(view.astype(np.int16) - background).max(axis=2) > 24).mean()
    return float(grey.std()), float(differs)


def test_the_editor_in_a_real_browser(browser_tools, tmp_path):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    for old in ARTIFACTS.glob("*.png"):
        old.unlink()
    print(f"\nscreenshots: {ARTIFACTS}")
    t0 = time.monotonic()
    marks: list[str] = []

    def mark(what: str) -> None:
        marks.append(f"{what} {time.monotonic() - t0:.1f}s")

    with _Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path) as page:
        driver = page.driver
        mark("page loaded")

        # The page is there and knows the scene: 1536 of the demo's 4036 Gaussians are in the cube's ROI.
        start = page.until_value("Inside", lambda v: re.fullmatch(r"\d+ of 4036 Gaussians", v), "showed a count")
        assert start == "1536 of 4036 Gaussians"
        assert page.value("ROI spec") == "box:-0.55,-0.55,0.025,0.55,0.55,1.1"
        mark("count shown")

        # The canvas shows the splats: not one flat colour.
        stats: list[tuple[float, float]] = []

        def drawn(_):
            stats.append(_not_blank(page.viewport()))
            return stats[-1][0] > 8.0 and stats[-1][1] > 0.05

        page.wait.until(drawn, f"the 3D view stayed blank; (std, non-background fraction) {stats[-1:]}")
        before = page.viewport("01-scene")
        mark("canvas drawn")
        std, fraction = _not_blank(before)
        print(f"scene: grey std {std:.1f}, {100 * fraction:.0f}% non-background pixels")

        # Move the ROI through the GUI: the count and the spec follow.
        page.type_into("Center X", "0.5")
        moved = page.until_value("Inside", lambda v: v not in ("", start), "changed after moving the ROI")
        assert re.fullmatch(r"\d+ of 4036 Gaussians", moved) and int(moved.split()[0]) < 1536
        assert page.value("ROI spec") == "box:-0.05,-0.55,0.025,1.05,0.55,1.1"
        page.viewport("02-roi-moved")
        page.type_into("Center X", "0")
        page.until_value("Inside", lambda v: v == start, "came back with the ROI")
        mark("ROI moved and back")

        # Run a short mock edit: the progress reaches the end and the preview becomes the final scene.
        before = page.viewport()
        page.click("Run")
        page.until_value("Status", lambda v: any(w in v for w in ("starting", "running", "done")), "said it started")
        previews = set()

        def finished(_):
            previews.add(page.value("Preview"))
            return page.value("Progress") == f"{ITERATIONS} of {ITERATIONS}" and page.value("Preview").startswith(
                "final"
            )

        WebDriverWait(driver, RUN_WAIT_S, poll_frequency=0.2).until(
            finished, f"the run never finished; status {page.value('Status')!r}"
        )
        mark("run finished")
        assert page.value("Preview") == f"final (step {ITERATIONS})"
        bar = driver.find_element(By.XPATH, "//*[@role='progressbar']")
        page.wait.until(lambda _: bar.get_attribute("aria-valuenow") == "100", "the progress bar did not fill")
        assert page.value("Status").startswith("run-0001: done"), page.value("Status")
        print(f"previews seen: {sorted(p for p in previews if p)}")

        # ... and the 3D view shows it: the cube's Gaussians were re-initialised and optimised.
        diffs: list[float] = []

        def changed(_):
            after = page.viewport()
            diffs.append(float(np.abs(after.astype(np.int16) - before.astype(np.int16)).mean()))
            return diffs[-1] > 1.0

        page.wait.until(changed, f"the 3D view did not change after the run; mean abs diff {diffs[-1:]}")
        page.viewport("03-final")
        assert _not_blank(page.viewport())[1] > 0.05
        mark("preview shown")
        print(f"after the run: mean abs pixel change {diffs[-1]:.2f}; timings: {', '.join(marks)}")
        assert (tmp_path / "ws" / "runs" / "run-0001" / "edited.ply").is_file()


def _mismatch(a: np.ndarray, b: np.ndarray) -> float:
    """The fraction of pixels whose colour differs by more than 40 levels in some channel."""
    return float((np.abs(a.astype(np.int16) - b.astype(np.int16)).max(axis=2) > 40).mean())


PREVIEW_EVERY = (10, 25)
UPRIGHT_MISMATCH = 0.2  # upright previews differ from the input only where G_e is (the cube: ~4 %); turned ~36 %


def test_mid_run_previews_are_drawn_in_the_scenes_frame(browser_tools, tmp_path):
    """While a run goes, every preview shows the untouched scene where the input showed it, at several "Preview
    every" values.

    The run is the built-in mock pipeline at its own size (64 px renders, 1200 iterations: the tiny settings never
    showed the fault), and the view is captured whenever the Preview field names a new step. Each capture is
    compared with the input's: outside the edited cube the pixels must be the input's. A preview drawn turned (the
    ground standing up, as viser drew a splat node that replaced another) differs on ~36 % of the pixels.
    """
    for old in ARTIFACTS.glob("preview-*.png"):
        old.unlink()
    with _Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path, "--iterations", "1200", tiny=False) as page:
        page.until_value("Inside", lambda v: re.fullmatch(r"\d+ of 4036 Gaussians", v), "showed a count")
        page.wait.until(lambda _: _not_blank(page.viewport())[1] > 0.05, "the 3D view stayed blank")
        time.sleep(1.0)  # the splats sorted and drawn
        before = page.viewport("preview-0-input")
        assert _mismatch(before, before) == 0.0
        seen: list[tuple[int, str, float]] = []
        for every in PREVIEW_EVERY:
            page.type_into("Preview every", str(every))
            page.until_value("Preview every", lambda v: v == str(every), f"kept {every}")
            page.click("Run")
            page.until_value("Preview", lambda v: v.startswith("step "), f"showed a mid-run preview (every {every})")
            deadline = time.monotonic() + RUN_WAIT_S
            while time.monotonic() < deadline:
                label = page.value("Preview")
                if label.startswith("final"):
                    break
                view = page.viewport(f"preview-every-{every}-{len(seen):02d}")
                seen.append((every, label, _mismatch(before, view)))
            page.until_value("Preview", lambda v: v.startswith("final"), "became the final scene")
            page.wait.until(lambda _: page.value("Status").endswith("done") or "done," in page.value("Status"),
                            "said the run is done")  # fmt: skip
        print("preview vs input, fraction of changed pixels: "
              + ", ".join(f"every {e} at {label!r}: {m:.3f}" for e, label, m in seen))  # fmt: skip
        assert {e for e, _, _ in seen} == set(PREVIEW_EVERY), seen  # each run was captured mid-way
        assert all(m < UPRIGHT_MISMATCH for _, _, m in seen), seen
        assert any(m > 0.01 for _, _, m in seen), seen  # previews are drawn while the run goes, not only at its end


START_SPEC = "box:-0.55,-0.55,0.025,0.55,0.55,1.1"
# (field, typed key by key, what must follow: the ROI spec it gives, or the start of the refusal shown)
TYPED = [
    ("Center Y", "-0.25", "box:-0.55,-0.8,0.025,0.55,0.3,1.1"),
    ("Center Y", "0", START_SPEC),
    ("Center X", "0.05", "box:-0.5,-0.55,0.025,0.6,0.55,1.1"),
    ("Center X", "-0.05", "box:-0.6,-0.55,0.025,0.5,0.55,1.1"),
    ("Center X", "1e9", "box:1e+09,-0.55,0.025,1e+09,0.55,1.1"),
    ("Center X", "0", START_SPEC),
    ("Rotate Z (deg)", "12.5", "rotated 12.5"),
    ("Rotate Z (deg)", "0", START_SPEC),
    ("Half size X", "-1", "refused: Half size X: -1 is at or below 0"),
    ("Half size X", "0.55", START_SPEC),
    ("Rotate X (deg)", "500", "refused: Rotate X (deg): 500 is above 180"),
    ("Rotate X (deg)", "0", START_SPEC),
    ("Center Z", "", "refused: Center Z is empty"),
    ("Center Z", "abc", "refused: Center Z: 'abc' is not a number"),
    ("Center Z", "0.5625", START_SPEC),
]


def test_typed_values_arrive_as_typed_or_are_refused_in_sight(browser_tools, tmp_path):
    """Each value of a table of awkward inputs (negative, decimal, exponent, out of range, empty, letters), typed
    key by key, arrives exactly (the ROI spec says so) or is refused with a message the user can see (inside the
    window at 1400 x 900); a refused Run says why above the button and in a notification; when the server stops,
    the page says so."""
    from dataclasses import replace

    from gaussedit.ui.roi_model import RoiModel, euler_deg_to_wxyz

    rotated = replace(RoiModel("box", (0.0, 0.0, 0.5625), (0.55, 0.55, 0.5375)),
                      wxyz=euler_deg_to_wxyz(0.0, 0.0, 12.5)).spec()  # fmt: skip
    with _Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path) as page:
        page.driver.set_window_size(1400, 900)
        page.until_value("ROI spec", lambda v: v == START_SPEC, "showed the starting ROI")
        for k, (label, text, expected) in enumerate(TYPED):
            page.type_keys(label, text)
            assert page.value(label) == text, (label, text, page.value(label))  # the field keeps what was typed
            if expected.startswith("refused: "):
                element, (top, bottom, height) = page.shown(expected[len("refused: "):])
                page.viewport(f"typed-{k:02d}-refused")
                assert element.is_displayed() and 0 <= top and bottom <= height, (label, text, top, bottom, height)
                assert page.value("ROI spec") == START_SPEC  # the ROI stayed where it was
            else:
                want = rotated if expected == "rotated 12.5" else expected
                page.until_value("ROI spec", lambda v: v == want, f"became {want} after typing {text!r} in {label}")
        page.until_value("Inside", lambda v: v == "1536 of 4036 Gaussians", "came back to the start")

        page.type_keys("Iterations", "12.5")
        page.click("Run")
        message = "Iterations: '12.5' is not a whole number"
        element, (top, bottom, height) = page.shown(f"error: {message}")
        assert 0 <= top and bottom <= height, (top, bottom, height)  # above Run, which the click brought in view
        notes = [e for e in page.driver.find_elements("xpath", f"//*[contains(normalize-space(.), 'Run: refused')]")
                 if e.is_displayed()]  # fmt: skip
        assert notes, "no notification for the refused Run"
        page.viewport("typed-run-refused")
        assert not (tmp_path / "ws" / "runs").exists() or not any((tmp_path / "ws" / "runs").iterdir())

        # The server goes away: the page says so instead of showing its last state as if nothing happened.
        proc = page.proc
        proc.send_signal(signal.SIGINT)
        page.until_value("Status", lambda v: v.startswith("the editor has stopped"), "said the editor stopped")
        page.shown("Connecting...")
        page.viewport("typed-server-gone")


def _frame_number(text: str) -> int:
    match = re.search(r"frame (\d+)$", text)
    return int(match.group(1)) if match else 0


def test_the_server_rendered_view_follows_the_camera_on_a_large_scene(browser_tools, tmp_path, shared_data):
    """plant.splat (113,648 Gaussians) with ``--view rendered``: the page shows the server's images, a drag on the
    canvas moves the camera and a new image of the scene from there follows, first at the adaptive scale, then
    at full size. The times are printed (this machine: docs/ui.md), not asserted."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    plant = shared_data / "splat" / "plant.splat"
    if not plant.is_file():
        pytest.skip(f"{plant} is not there (shared/data, see its README)")
    for old in ARTIFACTS.glob("server-*.png"):
        old.unlink()
    with _Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path, str(plant), "--view", "rendered") as page:
        page.until_value("Server view", lambda v: "(scale 1.00)" in v, "rendered a full-size frame")
        time.sleep(0.5)  # the image drawn behind the gizmo
        before = page.viewport("server-0-first")
        assert _not_blank(before)[1] > 0.05, _not_blank(before)
        first = _frame_number(page.value("Server view"))
        canvas = page.driver.find_element(By.TAG_NAME, "canvas")
        start = time.monotonic()
        # Orbit from an empty part of the view (the gizmo sits in the middle), in steps as a hand moves.
        drag = ActionChains(page.driver).move_to_element_with_offset(canvas, -450, 250).click_and_hold()
        for _ in range(8):
            drag = drag.move_by_offset(20, -5).pause(0.03)
        drag.release().perform()
        released = time.monotonic()
        page.until_value("Server view", lambda v: _frame_number(v) > first, "rendered the moved camera")
        page.until_value("Server view", lambda v: _frame_number(v) > first and "(scale 1.00)" in v,
                         "refined the still camera to full size")  # fmt: skip
        full_s, full = time.monotonic() - released, page.value("Server view")
        time.sleep(0.5)
        after = page.viewport("server-1-moved")
        assert _not_blank(after)[1] > 0.05, _not_blank(after)
        assert _mismatch(before, after) > 0.05, _mismatch(before, after)  # the scene seen from elsewhere
        print(f"server view on plant.splat: the drag took {released - start:.1f} s in software WebGL, "
              f"{_frame_number(full) - first} frames came meanwhile; the full-size frame of where it stopped was "
              f"read {full_s:.2f} s after the release: {full}")


def _blue_pixels(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: the demo cube's blue (and nothing grey, white or the ROI's yellow)."""
    rgb = image.astype(np.int16)
    return (rgb[..., 2] - rgb[..., 0] > 80) & (rgb[..., 2] - rgb[..., 1] > 40)


def _cube_blob(shot: np.ndarray) -> np.ndarray:
    """(H, W) bool: the largest blue blob left of the control panel (the cube; not the panel's blue buttons, nor
    the gizmo's thin blue ring and arrow)."""
    from scipy import ndimage

    blue = _blue_pixels(shot)
    blue[:, int(0.68 * shot.shape[1]) :] = False
    labels, n = ndimage.label(ndimage.binary_opening(blue, iterations=3))
    assert n > 0, "no blue blob on the screen"
    return labels == 1 + int(np.argmax(ndimage.sum(blue, labels, index=range(1, n + 1))))


def _cube_on_screen(shot: np.ndarray) -> tuple[float, float]:
    """(x, y) screenshot pixel at the middle of :func:`_cube_blob`."""
    ys, xs = np.nonzero(_cube_blob(shot))
    return float(np.median(xs)), float(np.median(ys))


def _cube_box(image: np.ndarray) -> tuple[slice, slice]:
    """The rows and columns of :func:`_cube_blob`'s bounding box, 6 pixels wider each way."""
    ys, xs = np.nonzero(_cube_blob(image))
    return slice(max(0, ys.min() - 6), ys.max() + 7), slice(max(0, xs.min() - 6), xs.max() + 7)


def _orange_pixels(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: the selection's highlight (the cube's blue mixed towards orange)."""
    rgb = image.astype(np.int16)
    return (rgb[..., 0] - rgb[..., 2] > 40) & (rgb[..., 0] > 110) & (rgb[..., 1] - rgb[..., 2] > 5)


def test_clicking_on_the_scene_selects_highlights_undoes_saves_and_runs(browser_tools, tmp_path):
    """Selection by clicking (issue 25): tick Click selects, click on the demo's cube: the Selected count names
    the cube's Gaussians and the view shows them highlighted; Undo takes it back; a second click, Save selection,
    and Run on the selection finish."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    from gaussedit.scene.selection import Selection

    for old in ARTIFACTS.glob("select-*.png"):
        old.unlink()
    with _Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path) as page:
        driver = page.driver
        page.until_value("Inside", lambda v: re.fullmatch(r"\d+ of 4036 Gaussians", v), "showed a count")
        page.type_into("Center X", "2.5")  # the ROI's gizmo away from the cube, so a click lands on the cube
        page.until_value("ROI spec", lambda v: v.startswith("box:1.95"), "followed the new centre")
        page.wait.until(lambda _: _blue_pixels(driver_screenshot(driver)).sum() > 200, "the cube was never drawn")
        shot = driver_screenshot(driver, ARTIFACTS / "select-0-scene.png")
        x, y = _cube_on_screen(shot)
        canvas = driver.find_element(By.TAG_NAME, "canvas")
        left, top, width, height = driver.execute_script(
            "const r = arguments[0].getBoundingClientRect(); return [r.left, r.top, r.width, r.height];", canvas)
        scale = shot.shape[1] / driver.execute_script("return window.innerWidth;")  # device pixels per CSS pixel
        offset = (int(x / scale - left - width / 2), int(y / scale - top - height / 2))  # from the canvas centre

        def click_cube() -> None:
            ActionChains(driver).move_to_element_with_offset(canvas, *offset).pause(0.2).click().perform()

        baseline = page.viewport()  # the ROI's yellow outline is orange enough: count what turns orange on the cube
        cube_pixels = int(_blue_pixels(baseline).sum())
        box = _cube_box(baseline)  # the cube's blob only: a hovered gizmo handle turns yellow

        def turned_orange() -> int:
            return int((_orange_pixels(page.viewport()) & ~_orange_pixels(baseline))[box].sum())

        page.field("Click selects").click()
        time.sleep(1.0)  # the page registers the click callback
        assert page.value("Selected").startswith("none")
        click_cube()
        selected = page.until_value("Selected", lambda v: re.match(r"\d+ of 4036 Gaussians \(1 step", v),
                                    "counted the clicked cube")  # fmt: skip
        count = int(selected.split()[0])
        assert 1000 <= count <= 1700, selected  # the demo's cube: 1536 Gaussians
        page.wait.until(lambda _: turned_orange() > 0.5 * cube_pixels,
                        "the selection was never highlighted")  # fmt: skip
        highlighted = page.viewport("select-1-clicked")
        print(f"selected {selected}; {int((_orange_pixels(highlighted) & ~_orange_pixels(baseline)).sum())} "
              f"pixels turned orange, {cube_pixels} blue before")
        page.click("Undo")
        page.until_value("Selected", lambda v: v.startswith("none"), "went back to none after Undo")
        page.wait.until(lambda _: turned_orange() < 50, "the highlight stayed")
        click_cube()
        page.until_value("Selected", lambda v: v.startswith(f"{count} of 4036"), "counted the cube again")
        page.click("Save selection")
        page.shown(f"saved workspace/selection.safetensors ({count} of 4036 Gaussians)")
        assert (tmp_path / "ws" / "selection.safetensors").is_file()
        page.field("Run edits the selection").click()
        page.click("Run")
        WebDriverWait(driver, RUN_WAIT_S, poll_frequency=0.2).until(
            lambda _: page.value("Preview").startswith("final"),
            f"the run on the selection never finished; status {page.value('Status')!r}",
        )
        driver_screenshot(driver, ARTIFACTS / "select-2-run.png")
        report = json.loads((tmp_path / "ws" / "runs" / "run-0001" / "report.json").read_text())
        roi = report["roi"]
        assert roi.startswith("select:") and Selection.load(roi.removeprefix("select:")).count == count, roi

        # The run's edit is a layer: hiding it shows the cube as it was, showing it again the edit (issue 26).
        page.shown("1. run-0001: a red sphere")
        edited_blue = int(_blue_pixels(page.viewport()).sum())
        page.click("Hide / show")
        page.until_value("Preview", lambda v: v == "0 of 1 layers", "said the layer was hidden")
        page.wait.until(lambda _: _blue_pixels(page.viewport()).sum() > 0.8 * cube_pixels,
                        "the cube did not come back when its edit was hidden")  # fmt: skip
        page.viewport("select-3-layer-hidden")
        page.click("Hide / show")
        page.until_value("Preview", lambda v: v == "1 of 1 layers", "said the layer was shown")
        page.wait.until(lambda _: abs(int(_blue_pixels(page.viewport()).sum()) - edited_blue) <= 0.1 * cube_pixels,
                        "the edit did not come back when its layer was shown")  # fmt: skip
        print(f"layer: cube pixels {cube_pixels}, edited {edited_blue}")


def driver_screenshot(driver, path: Path | None = None) -> np.ndarray:
    """The whole page as (H, W, 3) uint8 (saved to ``path`` when given)."""
    from PIL import Image

    png = driver.get_screenshot_as_png()
    if path is not None:
        path.write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
