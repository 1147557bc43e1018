"""A real headless Chromium (Debian's /usr/bin/chromium) driven by Playwright, for the viewer tests."""

from __future__ import annotations

import contextlib
import shutil
from pathlib import Path

import pytest

CHROMIUM = "/usr/bin/chromium"
INSTALL = "apt-get update && apt-get install -y chromium chromium-driver"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--no-first-run"]


@contextlib.contextmanager
def chromium_page(width: int = 1280, height: int = 800):
    """A page in a fresh headless Chromium; yields (page, console errors list)."""
    if not Path(CHROMIUM).is_file() and not shutil.which("chromium"):
        pytest.fail(f"the viewer tests need Debian's chromium: {INSTALL}")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("the viewer tests need Playwright for Python: pip install -e '.[dev]'")
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            errors: list[str] = []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            yield page, errors
        finally:
            browser.close()


def open_viewer(page, html: Path, timeout_ms: int = 60_000) -> None:
    """Load the replay page and wait until it has decoded its data and drawn a frame."""
    page.goto(Path(html).resolve().as_uri())
    page.wait_for_function("window.viewer && (window.viewer.ready || window.viewer.failed)", timeout=timeout_ms)
    failed = page.evaluate("window.viewer.failed || null")
    assert failed is None, f"the page failed: {failed}"
