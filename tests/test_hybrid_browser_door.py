"""A person at the teleop page opens the door by keys and the operator's assists, in a real
headless browser (Debian's chromium driven by playwright, as tests/test_hybrid_browser.py).
Its own module: playwright's sync API runs one instance at a time, and the page tests of
tests/test_hybrid_browser_task.py hold theirs for the module."""

import pytest
from support import wait_until

from test_hybrid_browser import CHROMIUM
from test_hybrid_browser_task import _get, door_page

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                "(Debian: apt-get install chromium; .ci/run does it)")


def test_key_presses_with_the_assists_open_the_door_in_the_browser():
    """A person at the page: '1' drives up and reaches (the approach runs on into the reach),
    '3' grasps (on into the turn and the pull), a drive key overrides the pull, '5' calls the
    pull again, and the door opens by the task's criteria, on the page and in the state."""
    with door_page(120) as (page, state_url):
        phases = _get(state_url)["assist"]["phases"]
        key = {name: str(k + 1) for k, name in enumerate(phases)}
        page.keyboard.press(key["approach"])
        wait_until(lambda: _get(state_url)["assist"]["phase"] == "grasp", 60, "the reach done")
        page.keyboard.press(key["grasp"])
        wait_until(lambda: (lambda s: s["assist"]["phase"] == "pull"
                            and s["task"]["hinge_rad"] > 0.1)(_get(state_url)), 60,
                   "the pull under way")
        page.keyboard.press("s")  # the person takes over the pull: backing up by a key
        wait_until(lambda: _get(state_url)["assist"]["phase"] is None, 5, "the override")
        assert _get(state_url)["task"]["outcome"] is None
        page.keyboard.press(key["pull"])
        st = wait_until(lambda: (lambda s: s if s["task"]["outcome"] else None)(
            _get(state_url)), 60, "the door open")
        assert st["task"]["outcome"] == "success" and st["task"]["latch_cleared"]
        page.wait_for_function(
            "document.getElementById('task_outcome').className === 'success' && "
            "document.getElementById('task_outcome').textContent.startsWith('success at')",
            timeout=5000)
