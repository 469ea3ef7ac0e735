"""The live view as a person sees it: ``serve``'s web viewer in headless Chromium, fed by a flying autopilot.

Needs Debian's ``chromium`` (/usr/bin/chromium) and Playwright for Python (the ``browser`` extra; never
``playwright install``): skipped, saying which is missing, where either is not there. The page is kept
off the network (docs/field-notes.md): every host name but 127.0.0.1 resolves to nothing. The screenshot is a test
artifact: in the test's temporary directory, and in ``out/test-artifacts/`` when that exists.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
from pathlib import Path

import pytest

from fcu.rerun.viewer import WebViewer, viewer_processes
from gcs_tools.sitl.launcher import Emulator, EmulatorOptions

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = [
    "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",  # the page calls fonts, GitHub, telemetry
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "out" / "test-artifacts"

pytestmark = [pytest.mark.browser, pytest.mark.timeout(180)]  # about 45 s: the viewer's wasm in a software renderer


def _missing(what: str) -> None:
    """Skip on a developer's machine; fail in CI, whose .ci/run installs both (a skip there would hide the test)."""
    if os.environ.get("CI") == "true":
        pytest.fail(f"{what} (CI installs it in .ci/run)")
    pytest.skip(what)


@pytest.fixture(autouse=True)
def _no_viewer_left_behind(tmp_path: Path):
    """Every viewer this test started (its state is under tmp_path) is gone after it, or the test fails."""
    yield
    left = viewer_processes(tmp_path)
    for pid in left:  # clean up first, then fail loudly
        os.kill(pid, signal.SIGKILL)
    assert not left, f"rerun viewer processes left running after the test: {left}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_web_viewer_shows_a_live_flight(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if not CHROMIUM.exists():
        _missing("Debian's chromium is not installed (/usr/bin/chromium; apt-get install chromium)")
    try:
        from playwright import sync_api
    except ImportError:
        _missing("Playwright for Python is not installed (pip install -e '.[browser]')")
    for var in ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME"):
        monkeypatch.setenv(var, str(tmp_path / "xdg" / var.lower()))
    # GIVEN serve's web viewer on 127.0.0.1 and an autopilot flying the paper's mission, paced at real
    # time, streaming to it
    with WebViewer(free_port(), free_port(), tmp_path / "viewer") as viewer:
        options = EmulatorOptions(lockstep=True, speed=1.0, scripted="paper", gcs_base_port=0, api_base_port=0,
                                  zenoh_base_port=free_port(), state_dir=tmp_path / "state",
                                  log_dir=tmp_path / "logs", duration_s=30.0, rerun=f"connect:{viewer.grpc_url}")
        with Emulator(options) as emulator:
            emulator.wait_ready(30.0)
            # WHEN a browser opens the page that serve prints
            with sync_api.sync_playwright() as p:
                browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_FLAGS)
                try:
                    page = browser.new_page(viewport={"width": 1600, "height": 900})
                    page.goto(viewer.url, timeout=30_000)
                    canvas = page.wait_for_selector("canvas", timeout=60_000)
                    page.wait_for_timeout(8_000)  # app up at ~1 s, data by ~1.5 s (docs/field-notes.md); a few s of flight
                    shot = tmp_path / "rerun_viewer.png"
                    page.screenshot(path=str(shot))
                    box = canvas.bounding_box()
                finally:
                    browser.close()
    if ARTIFACTS.is_dir():
        shutil.copy(shot, ARTIFACTS / shot.name)
    # THEN the viewer's canvas fills the page and it drew a layout with data (many colours: plots,
    # the 3D view, text), not the one-colour loading screen
    assert box is not None and box["width"] > 800 and box["height"] > 400
    colours = _distinct_colours(shot)
    assert colours > 200, f"the page looks empty ({colours} colours); see {shot}"


def _distinct_colours(png: Path) -> int:
    import matplotlib.image

    pixels = (matplotlib.image.imread(png)[..., :3] * 255).astype(int)
    return len({tuple(p) for p in pixels.reshape(-1, 3)[::7]})
