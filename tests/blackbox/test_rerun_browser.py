"""The live view as a person sees it: ``serve``'s web viewer in headless Chromium, fed by a flying autopilot.

Needs Debian's ``chromium`` (/usr/bin/chromium) and Playwright for Python (the ``browser`` extra; never
``playwright install``): skipped, saying which is missing, where either is not there. The page is kept
off the network (docs/field-notes.md): every host name but 127.0.0.1 resolves to nothing. The screenshot is a test
artifact: in the test's temporary directory, and in ``out/test-artifacts/`` when that exists.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import pytest

from fcu.rerun.viewer import WebViewer
from gcs_tools.sitl.launcher import free_port
from gcs_tools.sitl.pytest_plugin import TAG_VARIABLE

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",  # the page calls fonts, GitHub, telemetry
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "out" / "test-artifacts"
DRAWN_COLOURS = 200  # more distinct colours than this: a layout with data (plots, the 3D view, text)
DRAW_TIMEOUT_S = 60.0  # app up at ~1 s, data by ~1.5 s (docs/field-notes.md), in a software renderer

pytestmark = [pytest.mark.browser, pytest.mark.timeout(180)]  # about 45 s: the viewer's wasm in a software renderer


def _missing(what: str) -> None:
    """Skip on a developer's machine; fail in CI, whose .ci/run installs both (a skip there would hide the test)."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"{what} (CI installs it in .ci/run)")
    pytest.skip(what)


def test_the_web_viewer_shows_a_live_flight(emulator_factory, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if not CHROMIUM.exists():
        _missing("Debian's chromium is not installed (/usr/bin/chromium; apt-get install chromium)")
    try:
        from playwright import sync_api
    except ImportError:
        _missing("Playwright for Python is not installed (pip install -e '.[browser]')")
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / "xdg" / var.lower()))
    # the viewer and the browser carry the fixture's tag: its teardown checks that they have gone too
    monkeypatch.setenv(TAG_VARIABLE, emulator_factory.environment()[TAG_VARIABLE])
    # GIVEN serve's web viewer on 127.0.0.1 and an autopilot flying the paper's mission, paced at real
    # time, streaming to it
    with WebViewer(free_port("tcp"), free_port("tcp"), tmp_path / "viewer") as viewer:
        vehicle = emulator_factory(speed=1.0, scripted="paper", mavlink=False, duration_s=30.0,
                                   rerun=f"connect:{viewer.grpc_url}", ready_timeout_s=30.0)
        # WHEN a browser opens the page that serve prints
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_FLAGS)
            try:
                page = browser.new_page(viewport={"width": 1600, "height": 900})
                page.goto(viewer.url, timeout=30_000)
                canvas = page.wait_for_selector("canvas", timeout=60_000)
                shot = tmp_path / "rerun_viewer.png"
                deadline = time.monotonic() + DRAW_TIMEOUT_S
                while True:  # until it drew the flight (no event says so: look again every half second)
                    page.screenshot(path=str(shot))
                    colours = _distinct_colours(shot)
                    if colours > DRAWN_COLOURS or time.monotonic() > deadline:
                        break
                    page.wait_for_timeout(500)
                box = canvas.bounding_box()
            finally:
                browser.close()
        vehicle.stop()  # while its viewer is still there to take the sink's last rows
    if ARTIFACTS.is_dir():
        shutil.copy(shot, ARTIFACTS / shot.name)
    # THEN the viewer's canvas fills the page and it drew a layout with data (many colours: plots,
    # the 3D view, text), not the one-colour loading screen
    assert box is not None and box["width"] > 800 and box["height"] > 400
    assert colours > DRAWN_COLOURS, f"the page looks empty ({colours} colours after {DRAW_TIMEOUT_S:g} s); see {shot}"


def _distinct_colours(png: Path) -> int:
    """Distinct RGB colours among every 7th pixel (each packed into one integer: a set of tuples took 0.3 s of
    CPU a look, taken from the software renderer drawing the page)."""
    import matplotlib.image
    import numpy as np

    rgb = (matplotlib.image.imread(png)[..., :3] * 255).astype(np.int64).reshape(-1, 3)[::7]
    return len(np.unique((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]))
