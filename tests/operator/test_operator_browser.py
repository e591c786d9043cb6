"""End to end: headless Chromium drives the operator page of a controller running the simulator.

The controller runs in real time (MonotonicClock): the control loop in one thread, a
camera thread rendering the simulated venue at 15 fps through the oracle perception,
the operator view in a third. Chromium is driven over the DevTools protocol (the
``browser_page`` fixture in conftest.py; skipped when no Chromium is installed). The test
types the token, presses Start and Cancel on the page itself and checks that both the
server's control stack and the page's DOM see idle -> acquiring/escorting -> idle; a
screenshot is saved (and copied into the folder named by the environment variable
ESCORT_ROBOT_SCREENSHOT_DIR when it is set, to refresh docs/operator.png by hand).
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from escort_robot.sim.live import LiveSim
from escort_robot.sim.scenario import load_scenario
from escort_robot.types import Mode

pytestmark = pytest.mark.browser

TOKEN = "browser-test-token-0123456789"
RENDER_WH = (640, 360)
CAMERA_FPS = 15.0  # rendering at 30 fps would take most of a shared core for nothing
# Where a maintainer wants the screenshot kept; unset in CI.
SCREENSHOT_DIR_ENV = "ESCORT_ROBOT_SCREENSHOT_DIR"


# --------------------------------------------------------------- live controller


def live_sim(token: str, host: str = "127.0.0.1") -> LiveSim:
    scenario, _ = load_scenario("follow_to_goal")
    return LiveSim(
        scenario,
        overrides={"operator": {"port": 0, "token": token, "host": host}},
        render_wh=RENDER_WH,
        camera_fps=CAMERA_FPS,
    )


def _wait(pred: Callable[[], Any], timeout_s: float, what: str, errors: list[BaseException]) -> Any:
    """Poll ``pred`` until truthy; fail early with a controller thread's exception."""
    deadline = time.monotonic() + timeout_s
    while True:
        if errors:
            raise AssertionError(f"a controller thread failed: {errors[0]!r}") from errors[0]
        value = pred()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)


# ------------------------------------------------------------------------- test


def test_operator_page_runs_a_start_cancel_cycle(tmp_path: Path, browser_page: Any) -> None:
    page = browser_page
    with live_sim(TOKEN) as sim:
        page.call("Page.navigate", url=sim.server.url)

        def wait(pred: Callable[[], Any], timeout_s: float, what: str) -> Any:
            return _wait(pred, timeout_s, what, sim.errors)

        def dom_mode() -> str | None:
            mode: str | None = page.js("document.getElementById('mode')?.dataset.mode ?? null")
            return mode

        # The page loads, shows the live frame and the controller's mode.
        wait(lambda: page.js("document.readyState") == "complete", 10, "the page to load")
        wait(
            lambda: page.js("document.getElementById('frame').naturalWidth") > 0,
            10,
            "the live camera frame",
        )
        assert page.js("document.getElementById('frame').naturalWidth") == RENDER_WH[0]
        wait(lambda: dom_mode() == "idle", 5, "the idle mode badge")
        assert sim.stack.mode is Mode.IDLE
        assert page.js("document.getElementById('btn-start').disabled") is True  # locked

        # A wrong token is refused and leaves the console locked.
        page.js(
            "document.getElementById('token-input').value = 'not-the-token-at-all';"
            "document.getElementById('token-form').requestSubmit()"
        )
        wait(
            lambda: "refused" in page.js("document.getElementById('flash').textContent"),
            5,
            "the wrong token to be refused",
        )
        assert page.js("document.getElementById('token-form').dataset.state") == "locked"

        # The right token unlocks Start.
        page.js(
            f"document.getElementById('token-input').value = {json.dumps(TOKEN)};"
            "document.getElementById('token-form').requestSubmit()"
        )
        wait(
            lambda: page.js("document.getElementById('btn-start').disabled") is False,
            5,
            "Start to unlock",
        )

        # Start: the stack leaves idle, captures the reference and escorts.
        page.js("document.getElementById('btn-start').click()")
        wait(lambda: sim.stack.mode is not Mode.IDLE, 5, "the stack to leave idle")
        wait(lambda: dom_mode() in ("acquiring", "escorting"), 5, "the page to leave idle")
        wait(lambda: sim.stack.mode is Mode.ESCORTING, 8, "the stack to escort")
        wait(lambda: dom_mode() == "escorting", 5, "the page to show escorting")
        assert sim.enrolments == 1 and sim.stack.reference_captured
        # Let the robot get under way so the readouts show a moving escort.
        wait(
            lambda: page.js("parseFloat(document.getElementById('speed').textContent)") > 0.5,
            8,
            "the commanded speed on the page",
        )
        gap = page.js("parseFloat(document.getElementById('gap').textContent)")
        assert 0.3 < gap < 4.0
        assert page.js("document.getElementById('people').textContent").endswith("in view")
        shot = tmp_path / "operator.png"
        png = base64.b64decode(page.call("Page.captureScreenshot", format="png")["data"])
        shot.write_bytes(png)
        assert png[:8] == b"\x89PNG\r\n\x1a\n"
        keep_dir = os.environ.get(SCREENSHOT_DIR_ENV)
        if keep_dir:
            Path(keep_dir).mkdir(parents=True, exist_ok=True)
            shutil.copyfile(shot, Path(keep_dir) / "operator.png")

        # Cancel: back to idle on the server and on the page.
        page.js("document.getElementById('btn-cancel').click()")
        wait(lambda: sim.stack.mode is Mode.IDLE, 5, "the stack to return to idle")
        wait(lambda: dom_mode() == "idle", 5, "the page to return to idle")
        log = page.js("document.getElementById('events').textContent")
        assert "cancelled by operator" in log

    assert not sim.errors, sim.errors
    went = [(t.from_mode, t.to_mode) for t in sim.stack.counters.transitions]
    assert went[0] == (Mode.IDLE, Mode.ACQUIRING)
    assert (Mode.ACQUIRING, Mode.ESCORTING) in went
    assert went[-1][1] is Mode.IDLE
    assert all(to is not Mode.FAULT for _, to in went)


def test_off_loopback_the_page_shows_nothing_until_the_token(browser_page: Any) -> None:
    page = browser_page
    with live_sim(TOKEN, host="0.0.0.0") as sim:
        page.call("Page.navigate", url=sim.server.url)

        def wait(pred: Callable[[], Any], timeout_s: float, what: str) -> Any:
            return _wait(pred, timeout_s, what, sim.errors)

        def text(id_: str) -> str:
            value: str = page.js(f"document.getElementById({json.dumps(id_)})?.textContent ?? ''")
            return value

        wait(lambda: page.js("document.readyState") == "complete", 10, "the page to load")
        wait(lambda: "token to view" in text("link-text"), 10, "the page to ask for the token")
        time.sleep(0.5)  # a few polls: still nothing of the robot on the page
        assert page.js("document.getElementById('frame').naturalWidth") == 0
        assert page.js("document.getElementById('mode').dataset.mode") == "unknown"
        page.js(
            f"document.getElementById('token-input').value = {json.dumps(TOKEN)};"
            "document.getElementById('token-form').requestSubmit()"
        )
        wait(
            lambda: page.js("document.getElementById('frame').naturalWidth") == RENDER_WH[0],
            10,
            "the camera frame once unlocked",
        )
        wait(lambda: page.js("document.getElementById('mode').dataset.mode") == "idle", 5, "idle")
        assert page.js("document.getElementById('btn-start').disabled") is False
    assert not sim.errors, sim.errors
