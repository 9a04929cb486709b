"""End to end in a real headless browser (Debian's chromium driven by playwright).

`wlm teleop` runs as a subprocess; the page loads, a key press changes the command the simulation
receives, the robot moves, malformed / unknown / out-of-range websocket messages are rejected
while the loop keeps running, and closing the page brings the robot to a safe stop. A recorded
run's HTML replay opens offline. Skips only where chromium or playwright is missing (`.ci/run`
installs chromium).
"""

import json
import os
import shutil
import urllib.request

import pytest
from support import record_replay, teleop_subprocess, wait_until

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium")
                                        else None)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed "
                                "(Debian: apt-get install chromium; .ci/run does it)")


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api",
                                   reason="playwright is not installed (pip install playwright)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def _get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=5) as r:
        return json.loads(r.read())


@pytest.fixture(scope="module")
def teleop_server():
    with teleop_subprocess("--seconds", "90") as (url, proc, lines):
        assert url.startswith("http://127.0.0.1:")
        yield url, proc, lines


def test_teleop_page_end_to_end(browser, teleop_server):
    url, proc, lines = teleop_server
    state_url = url + "state.json"
    page = browser.new_page()
    page.goto(url)
    page.wait_for_function("window.teleop && teleop.limits !== null && teleop.states > 0",
                           timeout=15000)
    src = page.get_attribute("#view", "src")
    assert src.startswith("http://127.0.0.1:"), src  # the meshcat viewer, on loopback
    assert page.inner_text("#status") == "connected"

    before = _get(state_url)
    assert before["mode"] == "wbc" and before["command"]["vx"] == 0.0
    p0 = before["base_pos"]

    # a key press changes the command the simulation receives
    page.keyboard.press("w")
    page.keyboard.press("w")
    st = wait_until(lambda: (lambda s: s if s["applied_commands"][0] == pytest.approx(0.5) else None)(
        _get(state_url)), 5, "vx = 0.5 in the simulation")
    assert st["command"]["vx"] == pytest.approx(0.5)
    page.keyboard.press("ArrowUp")
    wait_until(lambda: _get(state_url)["command"]["target"][0] > before["command"]["target"][0], 5,
          "the gripper target to move forwards")
    page.keyboard.press("r")  # pitch the hand up, roll it
    page.keyboard.press("z")
    st = wait_until(lambda: (lambda s: s if s["command"]["grip_roll"] > 0.05 else None)(
        _get(state_url)), 5, "the hand's roll in the command")
    assert st["command"]["grip_pitch"] == pytest.approx(0.1)

    # the robot moves
    def moved():
        s = _get(state_url)
        return s if ((s["base_pos"][0] - p0[0]) ** 2 + (s["base_pos"][1] - p0[1]) ** 2) > 0.3 ** 2 \
            else None
    st = wait_until(moved, 10, "the robot to drive 0.3 m")
    assert not st["fallen"]
    assert st["measured"]["vx"] > 0.2 and st["limits"]["vx"][1] <= 1.25  # the WBC's range

    # the page shows the measured velocity next to the command, and the limits in force
    def measured_shown():
        text = page.inner_text("#readout")
        line = next((ln for ln in text.splitlines() if ln.endswith("(measured)")), None)
        return text if line and float(line.split()[1]) > 0.2 else None
    text = wait_until(measured_shown, 5, "the measured speed on the page")
    assert "limits vx [" in text and "wbc in charge" in text

    # malformed, unknown-key and out-of-range messages are rejected; the loop keeps running
    page.evaluate("teleop.sendRaw('{not json')")
    page.evaluate("teleop.send({type: 'command', turbo: 1})")
    page.evaluate("teleop.send({type: 'command', vx: 50})")
    page.wait_for_function("teleop.errors.length >= 3", timeout=5000)
    errors = page.evaluate("teleop.errors.map(e => e.error)")
    assert "malformed JSON" in errors[0]
    assert "unknown command keys" in errors[1]
    assert "out of range" in errors[2]
    assert "malformed JSON" in page.inner_text("#errors")
    s1 = _get(state_url)
    # still stepping (a fixed sleep is not enough when other jobs share the cores)
    s2 = wait_until(lambda: (lambda s: s if s["step"] > s1["step"] + 10 else None)(_get(state_url)),
               5, "the loop to keep stepping")
    assert proc.poll() is None
    assert s2["rejected"] == 3
    # nothing of the rejected ones applied: vx is still the 0.5 the keys set, or less if a stall of
    # the page's heartbeat timer (software-rendered viewer in the same browser) tripped the watchdog
    assert 0.0 <= s2["command"]["vx"] <= 0.5 + 1e-9, s2
    assert "turbo" not in s2["command"]

    # the page goes away: safe stop
    page.close()
    st = wait_until(lambda: (lambda s: s if s["safe_stop"] and s["command"]["vx"] == 0.0 else None)(
        _get(state_url)), 5, "the safe stop after the page closed")
    assert st["command"]["wz"] == 0.0
    assert proc.poll() is None


def test_recorded_replay_opens_offline(browser, tmp_path):
    path = record_replay(tmp_path / "replay.html", steps=20)
    html = path.read_text()
    assert "MeshCat.Viewer" in html and "http://" not in html.split("<script>")[0]
    page = browser.new_page()
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    page.goto(path.as_uri())
    page.wait_for_selector("canvas", timeout=10000)
    page.wait_for_timeout(300)
    outside = [u for u in requests if not u.startswith(("file:", "data:", "blob:"))]
    assert outside == []  # self-contained: nothing fetched from any server
    page.close()


def test_the_demos_replay_renders_the_task_offline(browser, tmp_path):
    from wlm.experiments.demo import show_episodes

    shown = show_episodes(("wbc",), tmp_path, time_limit=0.4, echo=lambda _: None)
    page = browser.new_page()
    requests = []
    page.on("request", lambda r: requests.append(r.url))
    page.goto(shown["replays"]["wbc"].as_uri())
    page.wait_for_selector("canvas", timeout=10000)
    page.wait_for_function("() => window.viewer && viewer.animator && viewer.animator.time > 0",
                           timeout=10000)  # the animation loaded and plays
    seen = page.evaluate("""() => ({
        controls: Array.from(document.querySelectorAll('.dg .property-name, .dg li.title'))
                       .map(e => e.textContent),
        duration: viewer.animator.duration,
        actions: viewer.animator.actions.length,
        tree: Object.keys(viewer.scene_tree.children.meshcat.children)})""")
    page.close()
    assert {"Animations", "play", "pause"} <= set(seen["controls"]), seen["controls"]
    assert seen["duration"] > 0.3 and seen["actions"] > 10
    assert {"robot", "scene"} <= set(seen["tree"]), seen["tree"]  # the robot and the fan
    assert [u for u in requests if not u.startswith(("file:", "data:", "blob:"))] == []
