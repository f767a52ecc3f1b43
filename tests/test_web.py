"""The web viewer in a real headless browser (Debian's chromium driven by Playwright),
against real servers started here on ephemeral ports: a retriever (gRPC + REST), a
controller in kinematic mode that queries it, and the gateway serving the built page.

Checked: the page loads and frames arrive; the character is posed from the MJCF geometry
exactly where the simulation put it; holding a key changes the velocity in the frames that
follow; picking a database changes the database named in the frames (and the colour); a
database registered at run time in the retriever appears in the picker; a recording
replays in the page. Screenshots are kept in artifacts/web/ (and, with
RACON_DOCS_SCREENSHOT=1, in docs/img/viewer.png).
"""

from __future__ import annotations

import asyncio
import math
import os
import shutil
import subprocess
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from racon.api.controller_server import ThreadedController
from racon.api.rest_client import RestClient, zip_database
from racon.database import registry
from racon.gateway.recording import read_recording
from racon.gateway.server import ThreadedGateway
from racon.gateway.settings import DEFAULT_WEB_DIR, GatewaySettings
from racon.runtime.retriever_server import ThreadedRetriever
from racon.runtime.settings import RetrieverSettings
from racon.serving.settings import ControllerSettings

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / "artifacts" / "web"
CHROMIUM = os.environ.get("RACON_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
DBS = ["locomotion", "cartwheel", "zombie"]
COLORS = {"locomotion": "#4d8fe0", "zombie": "#62b04a"}  # clients/web/src/colors.ts


def _bundle() -> Path:
    """The built viewer; built here with npm from the lockfile when it is missing."""
    index = DEFAULT_WEB_DIR / "index.html"
    if not index.exists():
        npm = shutil.which("npm")
        if npm is None:
            pytest.skip("npm is not installed: the web viewer cannot be built (make web)")
        web = DEFAULT_WEB_DIR.parent
        if not (web / "node_modules").exists():
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=web, check=True)
        subprocess.run([npm, "run", "build"], cwd=web, check=True)
    return DEFAULT_WEB_DIR


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no chromium at {CHROMIUM} (.ci/run installs Debian's chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        context = p.chromium.launch_persistent_context(
            profile,
            executable_path=CHROMIUM,
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1000, "height": 620},
        )
        yield context
        context.close()


@pytest.fixture(scope="module")
def servers(tmp_path_factory):
    web_dir = _bundle()
    retriever = RetrieverSettings(
        grpc_port=0, http_port=0, store_dir=tmp_path_factory.mktemp("store"), preload=DBS
    )
    with ThreadedRetriever(retriever) as r:
        controller = ControllerSettings(
            port=0,
            metrics_port=None,
            slots=4,
            threads=1,
            databases=DBS,
            checkpoint_poll_s=0,
            retriever_address=f"127.0.0.1:{r.grpc_port}",
        )
        with ThreadedController(controller) as c:
            gateway = GatewaySettings(
                port=0,
                controller_address=f"127.0.0.1:{c.port}",
                retriever_url=f"http://127.0.0.1:{r.http_port}",
                web_dir=web_dir,
            )
            with ThreadedGateway(gateway) as g:
                yield {"retriever": r, "controller": c, "gateway": g}


FAKE_GAMEPAD = """
window.__pad = {
  id: "scripted pad", index: 0, connected: true, mapping: "standard", timestamp: 0,
  axes: [0, 0, 0, 0],
  buttons: Array.from({ length: 17 }, () => ({ pressed: false, touched: false, value: 0 })),
};
Object.defineProperty(navigator, "getGamepads", { value: () => [window.__pad] });
"""


def _open(browser, url: str, init_script: str | None = None):
    page = browser.new_page()
    if init_script:
        page.add_init_script(init_script)
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on(
        "console",
        lambda m: problems.append(f"console: {m.text}") if m.type == "error" else None,
    )
    page.goto(url)
    page.wait_for_function("document.body.dataset.ready === '1'", timeout=30_000)
    return page, problems


def _since(page, t_ms: float) -> list[dict]:
    return page.evaluate(f"racon.history().filter(s => s.t > {t_ms})")


def _now(page) -> float:
    return page.evaluate("performance.now()")


def _wait_for(page, condition, timeout_s: float, what: str, poll_s: float = 0.25):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        page.wait_for_timeout(poll_s * 1000)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_live_viewer_frames_keys_databases(browser, servers):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    gateway = servers["gateway"]
    page, problems = _open(browser, gateway.url)
    try:
        page.wait_for_function("racon.frames() > 15", timeout=30_000)
        last = page.evaluate("racon.last()")
        assert last["mode"] == "kinematic" and last["goal"]["database"] == "locomotion"
        # The character drawn from the exported MJCF sits where MuJoCo put its bodies.
        assert page.evaluate("racon.fkError()") < 1e-3
        assert page.evaluate("racon.color()") == COLORS["locomotion"]
        assert page.inner_text("#mode") == "kinematic"
        assert page.inner_text("#policy").startswith("kinematic")

        # At first the stick is zero: the goal speed is 0 (kinematic mode may still play
        # a walking clip, along the heading it started with, +X).
        page.wait_for_timeout(1500)
        before = _since(page, _now(page) - 1000)
        assert before and all(s["goal_speed"] == 0 for s in before)

        # Hold Shift+A: full stick to the left of the camera, which looks along +X at first:
        # a run toward world +Y.
        t_press = _now(page)
        page.keyboard.down("Shift")
        page.keyboard.down("KeyA")
        try:
            # The echo's latency is benchmarked (racon bench serve); on a loaded machine it
            # can pass 1.5 s, so the response is measured from the first echoing frame.
            echoed = _wait_for(
                page,
                lambda: [s for s in _since(page, t_press) if s["goal_speed"] > 0],
                20,
                "a frame echoing the pressed stick",
            )
            t_echo = echoed[0]["t"]
            _wait_for(page, lambda: _since(page, t_echo + 1500), 20, "frames after the echo")
            page.wait_for_timeout(1000)
            after = _since(page, t_echo + 1500)
        finally:
            page.keyboard.up("KeyA")
            page.keyboard.up("Shift")
        assert min(s["goal_speed"] for s in after) > 3.5  # locomotion tops 4 m/s
        assert all(abs(s["goal_direction"] - math.pi / 2) < 0.05 for s in after)
        vx_before = sum(s["vx"] for s in before) / len(before)
        vy_before = sum(s["vy"] for s in before) / len(before)
        vx = sum(s["vx"] for s in after) / len(after)
        vy = sum(s["vy"] for s in after) / len(after)
        assert vy > 0.8 and abs(vx) < 0.5 * vy, (vx, vy)
        assert vy - vy_before > 0.8, (vx_before, vy_before, vx, vy)
        page.screenshot(path=str(ARTIFACTS / "viewer-walking.png"))

        # Pick zombie in the picker: the frames' goal, then their reference, say zombie.
        t_pick = _now(page)
        page.select_option("#database", "zombie")
        _wait_for(
            page,
            lambda: any(s["reference_database"] == "zombie" for s in _since(page, t_pick)),
            20,
            "a frame playing a zombie clip",
        )
        picked = _since(page, t_pick)
        assert picked[-1]["goal_database"] == "zombie"
        assert page.evaluate("racon.color()") == COLORS["zombie"]
        assert page.inner_text("#db") == "zombie"

        # The push button sends a goal (kinematic mode: the page says it acts in physics only).
        goal_before = page.evaluate("racon.last().goal.goal_id")
        page.click("#push")
        _wait_for(page, lambda: page.evaluate("racon.last().goal.goal_id") > goal_before, 10,
                  "the push in the goal echo")  # fmt: skip
        assert "physics mode only" in page.inner_text("#toasts")
        page.screenshot(path=str(ARTIFACTS / "viewer.png"))
        assert not problems, problems
    finally:
        page.close()


def test_gamepad_api_steers_with_a_dead_zone_and_switches_databases(browser, servers):
    page, problems = _open(browser, servers["gateway"].url, FAKE_GAMEPAD)
    try:
        page.wait_for_function("racon.frames() > 15", timeout=30_000)
        # Resting noise inside the dead zone: the goal stays a standstill.
        page.evaluate("window.__pad.axes = [0.1, 0.08, 0, 0]")
        page.wait_for_timeout(1500)
        assert all(s["goal_speed"] == 0 for s in _since(page, _now(page) - 1000))
        assert page.inner_text("#input").startswith("gamepad scripted pad")
        # Left stick fully up (the Gamepad API's y points down): forward, along +X.
        t_push = _now(page)
        page.evaluate("window.__pad.axes = [0, -1, 0, 0]")
        _wait_for(page, lambda: _since(page, t_push + 1500), 20, "frames after the stick moved")
        after = _since(page, t_push + 1500)
        assert min(s["goal_speed"] for s in after) > 3.5
        assert all(abs(s["goal_direction"]) < 0.05 for s in after)
        # RB: the next database in the picker (locomotion -> cartwheel).
        t_rb = _now(page)
        page.evaluate("window.__pad.buttons[5].pressed = true")
        page.wait_for_timeout(600)
        page.evaluate("window.__pad.buttons[5].pressed = false")
        _wait_for(
            page,
            lambda: any(s["goal_database"] == "cartwheel" for s in _since(page, t_rb)),
            20,
            "the database switched by RB",
        )
        assert page.evaluate("racon.database()") == "cartwheel"
        page.evaluate("window.__pad.axes = [0, 0, 0, 0]")
        assert not problems, problems
    finally:
        page.close()


def test_run_time_databases_appear_in_the_picker(browser, servers):
    r = servers["retriever"]
    api = RestClient(f"http://127.0.0.1:{r.http_port}")
    reply = api.register("zombie_live", [("zombie.zip", zip_database(registry.find("zombie")))])
    assert reply.status in (200, 201), reply.body
    page, problems = _open(browser, servers["gateway"].url)
    try:
        _wait_for(page, lambda: "zombie_live" in page.evaluate("racon.databases()"), 20,
                  "the run-time database in the picker")  # fmt: skip
        labels = page.eval_on_selector_all("#database option", "os => os.map(o => o.textContent)")
        live = next(t for t in labels if "zombie_live" in t)
        assert "retriever only" in live  # the controller loaded its databases at start
        assert not problems, problems
    finally:
        page.close()


def test_a_recording_replays_in_the_viewer(browser, servers, tmp_path):
    from racon_clients.scripted import parse_course, run_course

    out = tmp_path / "demo.jsonl"
    course = parse_course(
        [
            {"at_s": 0, "direction_deg": 0, "speed_mps": 1.2, "database": "locomotion"},
            {"at_s": 1.5, "direction_deg": 90, "speed_mps": 1.0, "database": "zombie"},
        ]
    )
    address = f"127.0.0.1:{servers['controller'].port}"
    with ThreadPoolExecutor(1) as pool:  # Playwright's sync API holds this thread's loop
        summary = pool.submit(asyncio.run, run_course(address, course, 3.0, record=str(out)))
        summary = summary.result(timeout=60)
    assert summary["frames"] >= 60
    settings = GatewaySettings(port=0, replay=out, web_dir=DEFAULT_WEB_DIR)
    with ThreadedGateway(settings) as gw:
        page, problems = _open(browser, gw.url)
        try:
            page.wait_for_function("racon.frames() > 20", timeout=30_000)
            assert "replay" in page.inner_text("#conn")
            assert page.evaluate("document.body.classList.contains('replay')")
            assert page.evaluate("racon.fkError()") < 1e-3
            _wait_for(page, lambda: page.evaluate("racon.last().reference.database") == "zombie",
                      20, "the zombie part of the recording")  # fmt: skip
            assert page.evaluate("racon.last().session_id") == read_recording(out).session_id
            page.screenshot(path=str(ARTIFACTS / "viewer-replay.png"))
            assert not problems, problems
        finally:
            page.close()


def test_docs_screenshot(browser, servers):
    """docs/img/viewer.png, in full quality, when asked for (RACON_DOCS_SCREENSHOT=1)."""
    if os.environ.get("RACON_DOCS_SCREENSHOT") != "1":
        pytest.skip("set RACON_DOCS_SCREENSHOT=1 to refresh docs/img/viewer.png")
    page, _ = _open(browser, servers["gateway"].url + "?quality=high")
    try:
        page.wait_for_function("racon.frames() > 15", timeout=30_000)
        page.keyboard.down("KeyW")
        page.keyboard.down("KeyA")
        page.wait_for_timeout(3500)
        out = REPO / "docs" / "img" / "viewer.png"
        out.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(out))
        page.keyboard.up("KeyW")
        page.keyboard.up("KeyA")
    finally:
        page.close()
