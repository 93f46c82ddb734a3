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

import re
import signal
import time

import numpy as np
import pytest
from browser_page import (  # noqa: F401 (browser_tools is a fixture)
    ARTIFACTS, DEADLINE_S, ITERATIONS, RUN_WAIT_S, Deadline, browser_tools, mismatch, not_blank, open_editor,
)

pytestmark = pytest.mark.slow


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

    with Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path) as page:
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
            stats.append(not_blank(page.viewport()))
            return stats[-1][0] > 8.0 and stats[-1][1] > 0.05

        page.wait.until(drawn, f"the 3D view stayed blank; (std, non-background fraction) {stats[-1:]}")
        before = page.viewport("01-scene")
        mark("canvas drawn")
        std, fraction = not_blank(before)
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
        assert not_blank(page.viewport())[1] > 0.05
        mark("preview shown")
        print(f"after the run: mean abs pixel change {diffs[-1]:.2f}; timings: {', '.join(marks)}")
        assert (tmp_path / "ws" / "runs" / "run-0001" / "edited.ply").is_file()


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
    with Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path, "--iterations", "1200", tiny=False) as page:
        page.until_value("Inside", lambda v: re.fullmatch(r"\d+ of 4036 Gaussians", v), "showed a count")
        page.wait.until(lambda _: not_blank(page.viewport())[1] > 0.05, "the 3D view stayed blank")
        time.sleep(1.0)  # the splats sorted and drawn
        before = page.viewport("preview-0-input")
        assert mismatch(before, before) == 0.0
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
                seen.append((every, label, mismatch(before, view)))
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
    with Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path) as page:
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
    with Deadline(DEADLINE_S), open_editor(browser_tools, tmp_path, str(plant), "--view", "rendered") as page:
        page.until_value("Server view", lambda v: "(scale 1.00)" in v, "rendered a full-size frame")
        time.sleep(0.5)  # the image drawn behind the gizmo
        before = page.viewport("server-0-first")
        assert not_blank(before)[1] > 0.05, not_blank(before)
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
        assert not_blank(after)[1] > 0.05, not_blank(after)
        assert mismatch(before, after) > 0.05, mismatch(before, after)  # the scene seen from elsewhere
        print(f"server view on plant.splat: the drag took {released - start:.1f} s in software WebGL, "
              f"{_frame_number(full) - first} frames came meanwhile; the full-size frame of where it stopped was "
              f"read {full_s:.2f} s after the release: {full}")
