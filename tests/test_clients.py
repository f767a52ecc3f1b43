"""The Python clients (gamepad/keyboard, scripted courses with recording, load generator)
and the Node client, against a real controller on loopback (ephemeral ports)."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import shutil
import subprocess
import time
from pathlib import Path

import pytest

try:
    from racon_clients.devices import Gamepad, gamepads, open_device
    from racon_clients.gamepad import PadConfig, play
    from racon_clients.loadgen import run_load
    from racon_clients.scripted import parse_course, run_course
    from racon_clients.sticks import KeyStick, Smoother, dead_zone, screen_to_world
except ImportError as exc:  # make test installs it; a bare pytest may not have
    raise ImportError(f"{exc}: install the clients with `make install-clients`") from exc
from typer.testing import CliRunner

from racon.api.controller_server import ThreadedController
from racon.cli import app
from racon.gateway.recording import read_recording
from racon.serving.settings import ControllerSettings

REPO = Path(__file__).resolve().parents[1]
NODE_CLIENT = REPO / "clients" / "node"
DBS = ["cartwheel", "zombie"]  # small committed databases: quick to load; top speed 2 m/s


# --- stick arithmetic ------------------------------------------------------------------------


def test_dead_zone_is_radial_and_rescaled():
    assert dead_zone(0.1, -0.1) == (0.0, 0.0)  # |v| = 0.14 < 0.15
    x, y = dead_zone(0.0, 0.15 + 0.85 / 2)
    assert x == 0.0 and y == pytest.approx(0.5)  # halfway out of the zone: half throw
    x, y = dead_zone(1.0, 1.0)
    assert math.hypot(x, y) == pytest.approx(1.0)  # clamped to the unit disc
    assert dead_zone(float("nan"), 0.5) == (0.0, 0.0)


def test_smoothing_ramps_and_settles():
    s = Smoother(tau_s=0.1)
    values = [s.update((1.0, 0.0), 1 / 30)[0] for _ in range(30)]
    assert values[0] == pytest.approx(1 - math.exp(-1 / 3))
    assert all(b > a for a, b in itertools.pairwise(values)) and values[-1] > 0.99
    for _ in range(60):
        s.update((0.0, 0.0), 1 / 30)
    assert s.value == (0.0, 0.0)  # snapped to exactly zero: the character stands
    assert Smoother(tau_s=0).update((0.3, 0.2), 0.1) == (0.3, 0.2)


def test_keys_make_a_stick():
    k = KeyStick()
    k.press("w")
    assert screen_to_world(*k.stick()) == (0.45, -0.0)
    k.press("+")
    k.press("\x1b[C")  # right arrow: world -Y
    assert screen_to_world(*k.stick()) == pytest.approx((0.0, -0.55))
    k.press(" ")
    assert k.stick() == (0.0, 0.0)
    for key in "p]q":
        k.press(key)
    assert k.events == ["push", "next", "quit"]


def test_without_a_gamepad_the_keyboard_is_chosen(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    assert gamepads() == []  # no joystick on this machine
    with pytest.raises(OSError, match="terminal"):  # the keyboard needs a tty; pytest has none
        open_device(asyncio.new_event_loop(), "auto")
    with pytest.raises(OSError, match="no gamepad"):
        open_device(asyncio.new_event_loop(), "gamepad")


def test_courses_are_checked():
    segs = parse_course([{"at_s": 2, "stick": [0, 1]}, {"at_s": 0, "direction_deg": 90}])
    assert [s.at_s for s in segs] == [0.0, 2.0] and segs[1].goal()["stick"] == (0.0, 1.0)
    for bad in ([], [{"direction_deg": 1}], [{"at_s": 0, "speeed": 1}],
                [{"at_s": 0, "stick": [0, 1], "speed_mps": 1}]):  # fmt: skip
        with pytest.raises(ValueError):
            parse_course(bad)


# --- against a real controller ---------------------------------------------------------------


@pytest.fixture(scope="module")
def controller():
    settings = ControllerSettings(
        port=0, metrics_port=None, slots=8, threads=1, databases=DBS, checkpoint_poll_s=0
    )
    with ThreadedController(settings) as proc:
        yield proc


def _address(proc) -> str:
    return f"127.0.0.1:{proc.port}"


class FakeJoystick:
    """pygame's joystick methods, with axes and buttons scripted over time."""

    def __init__(self, script):
        self.script = script
        self.t0 = time.monotonic()

    def _now(self):
        return self.script(time.monotonic() - self.t0)

    def get_name(self):
        return "scripted pad"

    def get_numaxes(self):
        return 4

    def get_numbuttons(self):
        return 8

    def get_axis(self, i):
        return self._now()[0][i] if i < 2 else 0.0

    def get_button(self, i):
        return i in self._now()[1]


@pytest.mark.e2e
def test_gamepad_client_dead_zone_smoothing_buttons(controller):
    def script(t):
        if t < 0.7:
            return (0.1, -0.06), set()  # resting noise inside the dead zone
        if t < 2.2:
            buttons = {5} if 1.2 < t < 1.4 else {0} if 1.6 < t < 1.8 else set()
            return (0.0, -1.0), buttons  # full up (SDL's y points down); RB, then A
        return (0.0, -1.0), {7}  # Start: quit

    pad = Gamepad(joystick=FakeJoystick(script))
    seen = {"speeds": []}
    t0 = time.monotonic()

    def on_frame(state):
        seen["state"] = state
        seen["speeds"].append((time.monotonic() - t0, state.frame.goal.speed_mps))

    summary = asyncio.run(
        play(_address(controller), pad, "cartwheel", 10.0, PadConfig(smoothing_s=0.12), on_frame)
    )
    state = seen["state"]
    assert summary["frames"] >= 30 and not summary["errors"]
    resting = [v for t, v in seen["speeds"] if t < 0.6]
    assert resting and all(v == 0.0 for v in resting)  # noise never moved the character
    xs = [s[0] for s in state.sent if s[0] > 0]
    assert any(0.1 < x < 0.9 for x in xs) and xs[-1] > 0.97  # a ramp, not a jump
    assert all(b >= a - 1e-9 for a, b in itertools.pairwise(xs))
    assert all(abs(s[1]) < 1e-9 for s in state.sent)  # up = world +X
    assert summary["database"] == "zombie"  # RB: the next database
    assert summary["final_goal_speed_mps"] == pytest.approx(2.0, abs=0.1)  # full throw
    assert summary["mode"] == "kinematic"


@pytest.mark.e2e
def test_scripted_course_is_recorded_and_readable(controller, tmp_path):
    course = parse_course(
        [
            {"at_s": 0, "direction_deg": 90, "speed_mps": 1.0, "database": "cartwheel"},
            {"at_s": 1.5, "direction_deg": 0, "speed_mps": 1.0, "database": "zombie"},
        ]
    )
    out = tmp_path / "course.jsonl"
    summary = asyncio.run(run_course(_address(controller), course, 3.0, record=str(out)))
    assert summary["frames"] >= 60 and not summary["errors"]
    first, second = summary["segments"]
    assert first["frames"] >= 30 and second["frames"] >= 30
    assert second["databases"] == ["zombie"]
    assert first["mean_speed_mps_second_half"] > 0.3
    rec = read_recording(out)
    assert len(rec.frames) == summary["frames"]
    assert rec.header["controller"]["databases"] == DBS
    assert rec.summary()["databases"] == DBS
    assert all("recv_s" in f and len(f["joint_angles_rad"]) == 28 for f in rec.frames)


@pytest.mark.e2e
def test_load_generator_reports_frames_intervals_and_errors(controller):
    report = asyncio.run(run_load(_address(controller), streams=4, seconds=2.0, warmup_s=0.5))
    assert report["errors"]["total"] == 0 and report["streams_failed"] == []
    # 4 streams x 2 s x 30 Hz = 240 frames; leave room for a machine busy with training
    assert report["frames_measured"] >= 150
    assert 20 <= report["interval_ms"]["p50"] <= 50
    assert report["interval_ms"]["p99"] >= report["interval_ms"]["p50"]
    assert report["bare_loop_interval_ms"]["n"] > 30


@pytest.mark.e2e
def test_cli_record_and_loadgen(controller, tmp_path):
    course = tmp_path / "course.yaml"
    course.write_text("- {at_s: 0, direction_deg: 45, speed_mps: 0.8, database: zombie}\n")
    out = tmp_path / "rec.jsonl"
    runner = CliRunner()
    result = runner.invoke(
        app,
        ["record", "--address", _address(controller), "--course", str(course),
         "--out", str(out), "--duration-s", "1.5"],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert len(read_recording(out).frames) >= 25
    result = runner.invoke(
        app,
        ["loadgen", "--address", _address(controller), "--streams", "2", "--seconds", "1",
         "--warmup-s", "0.2", "--out", str(tmp_path / "load.json")],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    report = json.loads((tmp_path / "load.json").read_text())
    assert report["streams"] == 2 and report["frames_measured"] > 20


# --- the Node client -------------------------------------------------------------------------


def _node_client_built() -> Path:
    """clients/node/dist/drive.js, built with npm from the lockfile if it is not there yet."""
    if shutil.which("node") is None:
        pytest.skip("node is not installed: the Node client cannot run here")
    drive = NODE_CLIENT / "dist" / "drive.js"
    if not drive.exists():
        npm = shutil.which("npm")
        assert npm, "node is here but npm is not: build clients/node with make node-client"
        if not (NODE_CLIENT / "node_modules").exists():
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=NODE_CLIENT, check=True)
        subprocess.run([npm, "run", "build"], cwd=NODE_CLIENT, check=True)
    return drive


@pytest.mark.e2e
def test_node_client_drives_a_character(controller):
    drive = _node_client_built()
    cmd = ["node", str(drive), "--address", _address(controller), "--database", "cartwheel",
           "--direction-deg", "90", "--speed", "1.0", "--seconds", "3",
           "--switch-to", "zombie", "--switch-at", "1.5"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout)
    assert s["controller_mode"] == "CONTROL_MODE_KINEMATIC" and s["errors"] == []
    assert s["frames"] >= 60  # 90 at 30 Hz; room for a busy machine
    assert s["goal_speed_mps"] == pytest.approx(1.0)
    assert s["goal_direction_rad"] == pytest.approx(math.pi / 2)
    assert s["goal_databases"] == ["cartwheel", "zombie"]
    assert "zombie" in s["reference_databases"]
    assert s["ticks"][1] - s["ticks"][0] >= s["frames"] - 1  # one frame per step, in order
