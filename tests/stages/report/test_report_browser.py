"""The report page opened in a real headless browser: Debian's Chromium driven by Playwright.

Checks that a person opening the page sees it whole: every image decoded (naturalWidth > 0), the preview video
playable, no console errors, page errors or network requests, no scripts, and the expected sections and text.
A full-page screenshot is saved in the test's tmp_path and its path recorded (printed, and as the JUnit
property `screenshot`).

Needs `/usr/bin/chromium` (`make browser`, Debian package `chromium`) and the `playwright` package (dev
extras; its own browser download, `playwright install`, is never used). Without them the test is skipped,
except under CI (`CI` set), where it fails.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.stages.report.sequence import ACCURACY, DAMAGE_LOST, SEQUENCE, WARNING_TEXT

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run"]


def _unavailable(reason: str) -> None:
    if os.environ.get("CI", "").lower() not in ("", "0", "false", "no"):
        pytest.fail(f"{reason}; CI must provide it (make test installs chromium and the dev extras)")
    pytest.skip(f"{reason} (install: make browser, or apt-get install chromium; pip install -e '.[dev]')")


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """A headless Chromium (Debian's) under Playwright; skipped when absent, except under CI."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("the playwright package is not installed")
    if not os.access(CHROMIUM, os.X_OK):
        _unavailable(f"{CHROMIUM} is missing")
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


def test_report_in_browser(browser: Any, rendered: Path, tmp_path: Path,
                           record_property: Callable[[str, object], None]) -> None:
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    console: list[str] = []
    errors: list[str] = []
    requests: list[str] = []
    page.on("console", lambda m: console.append(f"{m.type}: {m.text}") if m.type in ("error", "warning") else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: None if r.url.startswith("data:") else requests.append(r.url))
    url = rendered.resolve().as_uri()
    page.goto(url, wait_until="load")
    page.wait_for_function(
        "Array.from(document.querySelectorAll('video')).every(v => v.readyState >= 1 || v.error)", timeout=10_000)

    images = page.evaluate(
        "Array.from(document.images).map(i => ({alt: i.alt, complete: i.complete, width: i.naturalWidth}))")
    assert len(images) == 3
    assert all(i["complete"] and i["width"] > 0 for i in images), images
    videos = page.evaluate("Array.from(document.querySelectorAll('video')).map("
                           "v => ({ready: v.readyState, error: v.error && v.error.message, width: v.videoWidth}))")
    assert videos == [{"ready": videos[0]["ready"], "error": None, "width": 64}], videos
    assert console == [] and errors == [], (console, errors)
    assert requests == [url], requests  # the page itself; nothing else is fetched
    assert page.locator("script").count() == 0

    assert page.title() == f"OctoSense report: {SEQUENCE}"
    assert page.locator("h1").inner_text() == f"OctoSense report: {SEQUENCE}"
    assert f"sequence {SEQUENCE}" in page.locator("header .sub").first.inner_text()
    sections = page.locator("section.output h2").all_inner_texts()
    assert sections == ["raw", "decoded", "synced", "odometry", "ground_truth", "events"]
    statuses = page.locator("section.output .status").all_inner_texts()
    assert statuses == ["complete", "complete", "complete", "incomplete", "not run", "incomplete"]

    decoded = page.locator("#output-decoded")
    assert WARNING_TEXT in decoded.locator("ul.warnings li").inner_text()  # shown literally, not as HTML
    assert decoded.locator("ul.warnings b").count() == 0
    assert DAMAGE_LOST in decoded.inner_text()
    assert "no truth" in decoded.inner_text()
    synced = page.locator("#output-synced")
    accuracy_text = synced.inner_text()
    assert "ate_m" in accuracy_text and str(ACCURACY["ate_m"]) in accuracy_text
    assert synced.locator("figcaption").all_inner_texts() == ["clock residuals (qa/clock.png)", "drift (qa/drift.png)"]
    page.click("nav a[href='#output-synced']")  # in-page navigation works without JavaScript
    assert page.evaluate("location.hash") == "#output-synced"

    shot = tmp_path / "report.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    record_property("screenshot", str(shot))
    print(f"report screenshot: {shot}")
    page.close()
