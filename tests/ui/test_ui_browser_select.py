"""Selecting by clicking and the layers in a real browser (issues 25 and 26): tick Click selects, click on the
demo's cube, see it counted and highlighted, undo, save, run an edit on the selection, then hide and show its layer.
See browser_page.py for the browser and the page."""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest
from browser_page import (  # noqa: F401 (browser_tools is a fixture)
    ARTIFACTS, DEADLINE_S, RUN_WAIT_S, Deadline, browser_tools, driver_screenshot, open_editor,
)

pytestmark = pytest.mark.slow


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
    with Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path) as page:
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
