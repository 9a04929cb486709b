"""The teleop page in the door scene, in a real headless browser (Debian's chromium driven by
playwright, as tests/test_hybrid_browser.py): the task panel shows the hinge and the outcome,
a digit key calls an assist, a drive key overrides it and Esc stops it. (That the assists open
the door is tested without a browser in tests/test_hybrid_teleop_task.py.)"""

import contextlib
import json
import urllib.request

import pytest
from support import teleop_subprocess, wait_until

from test_hybrid_browser import ARGS, CHROMIUM

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                "(Debian: apt-get install chromium; .ci/run does it)")


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


@contextlib.contextmanager
def door_page(seconds: float):
    """(page, state URL) of the teleop page in the door scene, in headless chromium, once the
    page has its limits and a first state."""
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright is not installed (pip install playwright)")
    with teleop_subprocess("--seconds", str(seconds), "--scene", "door") as (url, _, _):
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
            page = browser.new_page()
            page.goto(url)
            page.wait_for_function("window.teleop && teleop.limits !== null && teleop.states > 0",
                                   timeout=15000)
            try:
                yield page, url + "state.json"
            finally:
                browser.close()


@pytest.fixture(scope="module")
def page_in_door_scene():
    with door_page(60) as page_and_url:
        yield page_and_url


def test_the_door_page_shows_the_task_and_keys_call_stop_and_override_assists(
        page_in_door_scene):
    page, state_url = page_in_door_scene
    assert page.is_visible("#task_box")
    text = page.inner_text("#task")
    assert "hinge 0.0" in text and "latch cleared no" in text and "s left" in text
    assert page.inner_text("#task_outcome") == "running"
    assert page.inner_text("#assists").split("\n")[0].startswith("1 approach")

    page.keyboard.press("1")  # approach
    wait_until(lambda: _get(state_url)["assist"]["phase"] == "approach", 5, "the approach")
    st = wait_until(lambda: (lambda s: s if s["applied_commands"][0] > 0.1 else None)(
        _get(state_url)), 10, "the assist driving up")
    page.wait_for_function("document.getElementById('assist_phase').textContent === 'approach'",
                           timeout=5000)
    page.keyboard.press("s")  # a drive key takes over, from the assist's command
    st = wait_until(lambda: (lambda s: s if s["assist"]["phase"] is None else None)(
        _get(state_url)), 5, "the override")
    assert st["command"]["vx"] < 0.3 - 0.2  # the assist's ~0.3 m/s less a key's 0.25
    page.keyboard.press("1")
    wait_until(lambda: _get(state_url)["assist"]["phase"] == "approach", 5, "the approach again")
    page.keyboard.press("Escape")  # stop
    wait_until(lambda: _get(state_url)["assist"]["phase"] is None, 5, "the stop")
    assert _get(state_url)["task"]["outcome"] is None
